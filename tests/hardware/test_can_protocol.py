"""Byte-level tests of the WAM CAN protocol against the layouts of Barrett's puck protocol (Barrett WAM manual, libbarrett).

Expected bytes are written out by hand from the layouts (not computed with the module)."""

from __future__ import annotations

import random

import pytest

from hardware.wam import can_protocol as cp

# --- identifiers: [G FFFFF TTTTT], G = 0x400, sender << 5, target ------------------------


def test_reply_ids_from_the_reference() -> None:
    assert cp.position_reply_id(3) == 0x463  # 0x403 | 3 << 5
    assert cp.property_reply_id(1) == 0x426  # 0x406 | 1 << 5
    assert cp.property_reply_id(10) == 0x546  # safety puck: 0x400 | 0x140 | 6
    assert [cp.position_reply_id(p) for p in cp.ARM_PUCK_IDS] == [0x423, 0x443, 0x463, 0x483]


def test_host_request_ids() -> None:
    assert cp.POSITION_REQUEST_ID == 0x404  # group GET P to group 4
    assert cp.TORQUE_FRAME_ID == 0x401  # SET T to group 1
    assert cp.group_message_id(0, 4) == 0x404
    assert cp.node_message_id(0, 10) == 0x00A  # host to the safety puck
    assert cp.node_message_id(0, 3) == 0x003
    assert cp.node_message_id(3, 0) == 0x060


def test_split_id() -> None:
    assert cp.split_id(0x463) == (True, 3, 3)
    assert cp.split_id(0x546) == (True, 10, 6)
    assert cp.split_id(0x00A) == (False, 0, 10)


@pytest.mark.parametrize("bad", [-1, 32, 100])
def test_node_ids_out_of_range_are_refused(bad: int) -> None:
    with pytest.raises(cp.CanProtocolError, match="0..31"):
        cp.node_message_id(0, bad)
    with pytest.raises(cp.CanProtocolError, match="0..31"):
        cp.group_message_id(bad, 3)


def test_split_id_refuses_non_11_bit() -> None:
    with pytest.raises(cp.CanProtocolError, match="11-bit"):
        cp.split_id(0x800)


# --- GET / SET: [prop & 0x7F] and [0x80 | prop, 0, value LE] -------------------------------


def test_get_is_one_byte() -> None:
    assert cp.encode_get(48) == b"\x30"  # GET P
    assert cp.encode_get(5) == b"\x05"  # GET STAT
    assert cp.encode_get(0) == b"\x00"  # GET VERS
    with pytest.raises(cp.CanProtocolError, match="0..127"):
        cp.encode_get(128)


def test_set_layout_little_endian() -> None:
    assert cp.encode_set(5, 2) == bytes([0x85, 0x00, 0x02, 0x00, 0x00, 0x00])  # wake: STAT = 2
    assert cp.encode_set(8, 2, 2) == bytes([0x88, 0x00, 0x02, 0x00])  # MODE = torque
    assert cp.encode_set(46, 6144) == bytes([0xAE, 0x00, 0x00, 0x18, 0x00, 0x00])  # VL2 1.5 m/s
    assert cp.encode_set(42, -2, 2) == bytes([0xAA, 0x00, 0xFE, 0xFF])
    assert cp.encode_set(68, 0x12345678) == bytes([0xC4, 0x00, 0x78, 0x56, 0x34, 0x12])


def test_set_value_range_checked() -> None:
    with pytest.raises(cp.CanProtocolError, match="2-byte"):
        cp.encode_set(5, 70000, 2)
    with pytest.raises(cp.CanProtocolError, match="2 or 4"):
        cp.encode_set(5, 1, 3)


def test_property_reply_decoding_sign_extends() -> None:
    assert cp.decode_set(bytes([0x85, 0x00, 0x02, 0x00])) == (5, 2)
    assert cp.decode_set(bytes([0xAA, 0x00, 0xFE, 0xFF])) == (42, -2)
    assert cp.decode_set(bytes([0xC4, 0x00, 0xFF, 0xFF, 0xFF, 0xFF])) == (68, -1)
    assert cp.decode_set(bytes([0xC4, 0x00, 0x00, 0x10, 0x00, 0x00])) == (68, 4096)
    assert cp.decode_set(bytes([0x80, 0x00, 0xFF, 0x7F])) == (0, 32767)
    assert cp.decode_set(bytes([0x80, 0x00, 0x00, 0x80])) == (0, -32768)


@pytest.mark.parametrize(
    "data, match",
    [
        (bytes([0x85, 0x00, 0x02]), "4 or 6"),
        (bytes([0x85, 0x00, 0x02, 0x00, 0x00]), "4 or 6"),
        (bytes([0x05, 0x00, 0x02, 0x00]), "0x80"),
    ],
)
def test_property_reply_malformed(data: bytes, match: str) -> None:
    with pytest.raises(cp.CanProtocolError, match=match):
        cp.decode_set(data)


def test_decode_request_tells_get_from_set() -> None:
    assert cp.decode_request(b"\x30") == (48, None)
    assert cp.decode_request(bytes([0x85, 0x00, 0x02, 0x00, 0x00, 0x00])) == (5, 2)
    with pytest.raises(cp.CanProtocolError):
        cp.decode_request(b"")
    with pytest.raises(cp.CanProtocolError, match="exactly 1"):
        cp.decode_request(b"\x30\x00")


# --- positions: 3 bytes big-endian 22-bit two's complement --------------------------------


@pytest.mark.parametrize(
    "data, count",
    [
        (bytes([0x3F, 0xFF, 0xFE]), -2),  # the protocol's own example
        (bytes([0x3F, 0xFF, 0xFF]), -1),
        (bytes([0x00, 0x00, 0x00]), 0),
        (bytes([0x00, 0x00, 0x01]), 1),
        (bytes([0x00, 0x01, 0x00]), 256),
        (bytes([0x01, 0x00, 0x00]), 65536),
        (bytes([0x1F, 0xFF, 0xFF]), 2**21 - 1),  # largest
        (bytes([0x20, 0x00, 0x00]), -(2**21)),  # smallest
    ],
)
def test_position_decoding(data: bytes, count: int) -> None:
    assert cp.decode_position(data) == count
    assert cp.encode_position(count) == data


def test_position_bits_outside_the_22_bit_field_are_ignored() -> None:
    assert cp.decode_position(bytes([0xFF, 0xFF, 0xFE])) == -2
    assert cp.decode_position(bytes([0xC0, 0x00, 0x05])) == 5


def test_position_length_and_range_checked() -> None:
    with pytest.raises(cp.CanProtocolError, match="3 data bytes"):
        cp.decode_position(b"\x00\x01")
    with pytest.raises(cp.CanProtocolError, match="22-bit"):
        cp.encode_position(2**21)


# --- packed torques: ATPPPPPP AAAAAAaa aaaaaaBB BBBBbbbb bbbbCCCC CCcccccc ccDDDDDD dddddddd


@pytest.mark.parametrize(
    "values, frame, n_clamped",
    [
        ((0, 0, 0, 0), "AA 00 00 00 00 00 00 00", 0),
        # A = -1 = 11111111111111: all of byte 1, the top six bits of byte 2.
        ((-1, 0, 0, 0), "AA FF FC 00 00 00 00 00", 0),
        # D = -1: the low six bits of byte 6 and all of byte 7.
        ((0, 0, 0, -1), "AA 00 00 00 00 00 3F FF", 0),
        # A = 8191 = 01111111111111, B = -8191 = 10000000000001.
        ((8191, -8191, 0, 0), "AA 7F FE 00 10 00 00 00", 0),
        # A = 1, B = -1, C = 8191, D = -8192 -> clamped to -8191.
        ((1, -1, 8191, -8192), "AA 00 07 FF F7 FF E0 01", 1),
    ],
)
def test_torque_packing_by_hand(values: tuple[int, int, int, int], frame: str, n_clamped: int) -> None:
    data, n = cp.pack_torques(values)
    assert data == bytes.fromhex(frame)
    assert n == n_clamped


def test_torque_byte_zero_is_set_t() -> None:
    data, _ = cp.pack_torques((5, 6, 7, 8))
    assert data[0] == 0x80 | 42 == 0xAA
    assert len(data) == 8


def test_torque_saturation_at_8191() -> None:
    data, n = cp.pack_torques((100000, -100000, 8192, -8192))
    assert n == 4
    assert cp.unpack_torques(data) == (42, (8191, -8191, 8191, -8191))
    assert data == bytes.fromhex("AA 7F FE 00 17 FF E0 01")


def _pack_by_bit_string(values: tuple[int, ...]) -> bytes:
    """Independent oracle: concatenate four 14-bit two's-complement fields, MSB first."""
    bits = "".join(format(v & 0x3FFF, "014b") for v in values)
    return bytes([0xAA]) + int(bits, 2).to_bytes(7, "big")


def test_torque_round_trip_random() -> None:
    rng = random.Random(1)
    for _ in range(2000):
        values = tuple(rng.randint(-8191, 8191) for _ in range(4))
        data, n = cp.pack_torques(values)
        assert n == 0
        assert data == _pack_by_bit_string(values)
        assert cp.unpack_torques(data) == (42, values)


def test_torque_frame_malformed() -> None:
    with pytest.raises(cp.CanProtocolError, match="8 data bytes"):
        cp.unpack_torques(b"\xaa\x00")
    with pytest.raises(cp.CanProtocolError, match="4 values"):
        cp.pack_torques((1, 2, 3))


# --- property tables by VERS ---------------------------------------------------------------


def test_current_motor_table_is_the_reference() -> None:
    t = cp.property_table("motor", 175)
    assert {k: t[k] for k in ("VERS", "STAT", "MODE", "T", "MT", "P", "CTS", "IPNM")} == {
        "VERS": 0, "STAT": 5, "MODE": 8, "T": 42, "MT": 43, "P": 48, "CTS": 68, "IPNM": 86,
    }


def test_current_safety_table_is_the_reference() -> None:
    t = cp.property_table("safety", 61)
    assert {k: t[k] for k in ("ZERO", "PEN", "SAFE", "VL1", "VL2", "TL1", "TL2", "IFAULT")} == {
        "ZERO": 42, "PEN": 43, "SAFE": 44, "VL1": 45, "VL2": 46, "TL1": 47, "TL2": 48, "IFAULT": 55,
    }
    assert t["MODE"] == 8 and t["VERS"] == 0


@pytest.mark.parametrize("role, vers", [("motor", 40), ("motor", 62), ("safety", 60), ("safety", 1)])
def test_unknown_firmware_refused_clearly(role: str, vers: int) -> None:
    with pytest.raises(cp.UnsupportedFirmwareError, match=f"VERS={vers}") as info:
        cp.property_table(role, vers)
    assert "Barrett" in str(info.value)


def test_unknown_role_refused() -> None:
    with pytest.raises(cp.CanProtocolError, match="role"):
        cp.property_table("hand", 200)
