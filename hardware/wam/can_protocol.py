"""Barrett WAM CAN protocol: pure encode/decode of frames, no I/O.

Facts of Barrett's proprietary puck protocol (not CANopen; Barrett WAM manual, libbarrett):

* 1 Mbit/s, 11-bit identifiers laid out ``[G FFFFF TTTTT]``: ``G`` (0x400) marks a group
  message, ``FFFFF`` is the sender's node id, ``TTTTT`` the target node or group. The host is
  node 0.
* Nodes: arm pucks 1-4, force/torque sensor 8, safety puck 10, hand 11-14.
  Groups: 0 all pucks but the safety puck, 1 lower-arm torques (pucks 1-4), 3 position
  feedback, 4 whole-WAM property, 6 property feedback.
* GET is one data byte ``[prop & 0x7F]``; SET is ``[0x80 | prop, 0, value little-endian]``
  with a 2- or 4-byte value. Property replies go to group 6 (``0x406 | id << 5``) in the SET
  layout and are sign-extended.
* Positions: a GET P to group 4 (``0x404``) makes each puck answer on ``0x403 | id << 5``
  with 3 bytes, a big-endian 22-bit two's-complement count (``3F FF FE`` = -2).
* Torques: SET T to group 1 (``0x401``), 8 bytes: ``0x80 | T`` then four 14-bit
  two's-complement values (pucks 1..4 by PIDX), clamped to +-8191, packed MSB-first
  ``ATPPPPPP AAAAAAaa aaaaaaBB BBBBbbbb bbbbCCCC CCcccccc ccDDDDDD dddddddd``.

Property numbers depend on the firmware version (property VERS, which is 0 in every firmware,
as is STAT = 5): :func:`property_table` maps a VERS to ``{name: id}`` and refuses versions
whose numbers are not known here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

from core.errors import DeviceError

# --- identifiers ---------------------------------------------------------------------------

GROUP_BIT = 0x400
NODE_MASK = 0x1F
MAX_NODE_ID = 31

HOST_ID = 0
ARM_PUCK_IDS: tuple[int, ...] = (1, 2, 3, 4)
FORCE_TORQUE_ID = 8
SAFETY_PUCK_ID = 10
HAND_PUCK_IDS: tuple[int, ...] = (11, 12, 13, 14)

GROUP_ALL_BUT_SAFETY = 0
GROUP_LOWER_ARM = 1  # the packed torque frame goes here
GROUP_POSITION = 3  # position replies
GROUP_WAM_PROPERTY = 4  # the group GET P goes here
GROUP_PROPERTY_REPLY = 6

# Property ids shared by every firmware: they are what lets the host ask for VERS first.
PROP_VERS = 0
PROP_STAT = 5

STAT_RESET = 0
STAT_READY = 2

# Motor puck MODE values.
MODE_IDLE = 0
MODE_TORQUE = 2
MODE_PID = 3

# Safety puck MODE values (set by a person with the pendant; see can_driver for who may do what).
SAFETY_ESTOP = 0
SAFETY_IDLE = 1
SAFETY_ACTIVE = 2

TORQUE_LIMIT = 8191  # largest magnitude of one packed 14-bit torque value (puck units)
POSITION_BITS = 22
POSITION_MIN = -(1 << (POSITION_BITS - 1))
POSITION_MAX = (1 << (POSITION_BITS - 1)) - 1


class CanProtocolError(DeviceError, ValueError):
    """A frame or value does not fit the WAM CAN protocol."""


class UnsupportedFirmwareError(CanProtocolError):
    """The property numbers of this firmware version (VERS) are not known."""


def _check_node(name: str, value: int) -> None:
    if not (0 <= value <= MAX_NODE_ID):
        raise CanProtocolError(f"{name} must be a node or group id in 0..{MAX_NODE_ID}, got {value!r}")


def node_message_id(sender: int, target: int) -> int:
    """11-bit id of a message from node ``sender`` to node ``target``: ``sender << 5 | target``."""
    _check_node("sender", sender)
    _check_node("target", target)
    return (sender << 5) | target


def group_message_id(sender: int, group: int) -> int:
    """11-bit id of a message from node ``sender`` to ``group``: ``0x400 | sender << 5 | group``."""
    _check_node("sender", sender)
    _check_node("group", group)
    return GROUP_BIT | (sender << 5) | group


def split_id(arbitration_id: int) -> tuple[bool, int, int]:
    """``(is_group, sender, target_or_group)`` of an 11-bit identifier."""
    if not (0 <= arbitration_id <= 0x7FF):
        raise CanProtocolError(f"arbitration_id must be an 11-bit id 0..0x7FF, got {arbitration_id!r}")
    return (
        bool(arbitration_id & GROUP_BIT),
        (arbitration_id >> 5) & NODE_MASK,
        arbitration_id & NODE_MASK,
    )


def position_reply_id(puck_id: int) -> int:
    """Id a puck answers a group GET P on: ``0x403 | id << 5`` (puck 3 -> 0x463)."""
    return group_message_id(puck_id, GROUP_POSITION)


def property_reply_id(node_id: int) -> int:
    """Id a node answers a GET on: ``0x406 | id << 5`` (puck 1 -> 0x426)."""
    return group_message_id(node_id, GROUP_PROPERTY_REPLY)


TORQUE_FRAME_ID = GROUP_BIT | (HOST_ID << 5) | GROUP_LOWER_ARM  # 0x401
POSITION_REQUEST_ID = GROUP_BIT | (HOST_ID << 5) | GROUP_WAM_PROPERTY  # 0x404


# --- GET / SET / property replies ----------------------------------------------------------


def _check_prop(prop: int) -> None:
    if not (0 <= prop <= 0x7F):
        raise CanProtocolError(f"prop must be a property id in 0..127, got {prop!r}")


def encode_get(prop: int) -> bytes:
    """GET request data: one byte ``prop & 0x7F``."""
    _check_prop(prop)
    return bytes((prop & 0x7F,))


def encode_set(prop: int, value: int, n_value_bytes: int = 4) -> bytes:
    """SET data ``[0x80 | prop, 0, value little-endian]`` with a 2- or 4-byte value.

    Negative values are written in two's complement; the value must fit the chosen width."""
    _check_prop(prop)
    if n_value_bytes not in (2, 4):
        raise CanProtocolError(f"n_value_bytes must be 2 or 4, got {n_value_bytes!r}")
    bits = 8 * n_value_bytes
    lo, hi = -(1 << (bits - 1)), (1 << bits) - 1
    if not isinstance(value, int) or not (lo <= value <= hi):
        raise CanProtocolError(
            f"value {value!r} does not fit a {n_value_bytes}-byte SET (accepted {lo}..{hi})"
        )
    return bytes((0x80 | prop, 0)) + (value & hi).to_bytes(n_value_bytes, "little")


def encode_property_reply(prop: int, value: int, n_value_bytes: int = 4) -> bytes:
    """Data of a property reply (group 6): the SET layout."""
    return encode_set(prop, value, n_value_bytes)


def _sign_extend(raw: int, bits: int) -> int:
    sign = 1 << (bits - 1)
    return (raw ^ sign) - sign


def decode_set(data: bytes | bytearray | Sequence[int]) -> tuple[int, int]:
    """``(prop, value)`` of a SET frame or property reply; the value is sign-extended.

    Accepts 4 bytes (2-byte value) or 6 bytes (4-byte value) with the SET bit 0x80 set;
    byte 1 is reserved and not checked."""
    n = len(data)
    if n not in (4, 6):
        raise CanProtocolError(f"a SET / property reply has 4 or 6 data bytes, got {n}")
    b0 = data[0]
    if not b0 & 0x80:
        raise CanProtocolError(f"a SET / property reply starts with 0x80 | prop, got 0x{b0:02X}")
    raw = int.from_bytes(bytes(data[2:]), "little")
    return b0 & 0x7F, _sign_extend(raw, 8 * (n - 2))


decode_property_reply = decode_set


def decode_request(data: bytes | bytearray | Sequence[int]) -> tuple[int, int | None]:
    """What a puck received: ``(prop, None)`` for a GET, ``(prop, value)`` for a SET."""
    n = len(data)
    if n == 0:
        raise CanProtocolError("an empty frame is neither a GET nor a SET")
    if not data[0] & 0x80:
        if n != 1:
            raise CanProtocolError(f"a GET has exactly 1 data byte, got {n}")
        return data[0] & 0x7F, None
    return decode_set(data)


# --- positions -----------------------------------------------------------------------------


def encode_position(count: int) -> bytes:
    """3-byte big-endian 22-bit two's-complement position ``[00MMMMMM][mmmmmmmm][LLLLLLLL]``."""
    if not (POSITION_MIN <= count <= POSITION_MAX):
        raise CanProtocolError(
            f"position count {count!r} outside the 22-bit range {POSITION_MIN}..{POSITION_MAX}"
        )
    return (count & 0x3FFFFF).to_bytes(3, "big")


def decode_position(data: bytes | bytearray | Sequence[int]) -> int:
    """Signed count of a 3-byte position reply (``3F FF FE`` -> -2).

    The two top bits of byte 0 are outside the 22-bit field and are ignored."""
    if len(data) != 3:
        raise CanProtocolError(f"a position reply has 3 data bytes, got {len(data)}")
    raw = ((data[0] & 0x3F) << 16) | (data[1] << 8) | data[2]
    return _sign_extend(raw, POSITION_BITS)


# --- packed torques ------------------------------------------------------------------------


def clamp_torque(value: int) -> int:
    """Clamp one puck-unit torque to +-8191."""
    return TORQUE_LIMIT if value > TORQUE_LIMIT else (-TORQUE_LIMIT if value < -TORQUE_LIMIT else value)


def pack_torques_into(buf: bytearray, values: Sequence[int], prop: int = 42) -> int:
    """Write the 8-byte packed torque frame for pucks 1..4 into ``buf`` (len >= 8).

    ``values`` are four integer torques in puck units; each is clamped to +-8191 first.
    Returns how many of the four were clamped. No allocation besides Python ints: this is the
    per-tick path."""
    n_clamped = 0
    word = 0
    for v in values[:4]:
        iv = int(v)
        if iv > TORQUE_LIMIT:
            iv, n_clamped = TORQUE_LIMIT, n_clamped + 1
        elif iv < -TORQUE_LIMIT:
            iv, n_clamped = -TORQUE_LIMIT, n_clamped + 1
        word = (word << 14) | (iv & 0x3FFF)
    buf[0] = 0x80 | (prop & 0x7F)
    # 56 bits of payload, most significant first.
    buf[1] = (word >> 48) & 0xFF
    buf[2] = (word >> 40) & 0xFF
    buf[3] = (word >> 32) & 0xFF
    buf[4] = (word >> 24) & 0xFF
    buf[5] = (word >> 16) & 0xFF
    buf[6] = (word >> 8) & 0xFF
    buf[7] = word & 0xFF
    return n_clamped


def pack_torques(values: Sequence[int], prop: int = 42) -> tuple[bytes, int]:
    """``(8-byte packed torque frame data, number of clamped values)``; see :func:`pack_torques_into`."""
    if len(values) != 4:
        raise CanProtocolError(f"a packed torque frame carries 4 values, got {len(values)}")
    _check_prop(prop)
    buf = bytearray(8)
    n = pack_torques_into(buf, values, prop)
    return bytes(buf), n


def unpack_torques(data: bytes | bytearray | Sequence[int]) -> tuple[int, tuple[int, int, int, int]]:
    """``(prop, (a, b, c, d))`` of an 8-byte packed torque frame, values sign-extended from 14 bits."""
    if len(data) != 8:
        raise CanProtocolError(f"a packed torque frame has 8 data bytes, got {len(data)}")
    if not data[0] & 0x80:
        raise CanProtocolError(f"a packed torque frame starts with 0x80 | prop, got 0x{data[0]:02X}")
    word = int.from_bytes(bytes(data[1:8]), "big")
    vals = tuple(_sign_extend((word >> shift) & 0x3FFF, 14) for shift in (42, 28, 14, 0))
    return data[0] & 0x7F, (vals[0], vals[1], vals[2], vals[3])


# --- property tables by firmware version ---------------------------------------------------


@dataclass(frozen=True)
class PropertyTable:
    """Property numbers ``{name: id}`` valid for firmware ``vers_min <= VERS <= vers_max``
    (``vers_max`` None: no known upper end)."""

    role: str
    vers_min: int
    vers_max: int | None
    props: Mapping[str, int]

    def covers(self, vers: int) -> bool:
        return vers >= self.vers_min and (self.vers_max is None or vers <= self.vers_max)


# Current firmware. Safety puck (VERS >= 61): the numbers of the Barrett manual. Motor pucks: the
# manual's numbers (STAT 5, MODE 8, T 42, MT 43, P 48, CTS 68, IPNM 86) hold from VERS 65 on in
# the property lists libbarrett generates from Barrett's firmware sources (identical up to its
# newest list, VERS >= 175); PIDX (70) comes from the same lists. VERS 61-64 motor firmware
# numbers CTS/IPNM differently and VERS < 61 uses one older list for both roles.
#
# Older firmware: add a PropertyTable here with the numbers from Barrett's documentation for that
# VERS (do not guess: a wrong id silently reads or writes another property). Until then such
# firmware is refused by property_table().
_MOTOR_CURRENT = MappingProxyType(
    {"VERS": 0, "STAT": 5, "MODE": 8, "T": 42, "MT": 43, "P": 48, "CTS": 68, "PIDX": 70, "IPNM": 86}
)
_SAFETY_CURRENT = MappingProxyType(
    {
        "VERS": 0,
        "STAT": 5,
        "MODE": 8,
        "ZERO": 42,
        "PEN": 43,
        "SAFE": 44,
        "VL1": 45,
        "VL2": 46,
        "TL1": 47,
        "TL2": 48,
        "IFAULT": 55,
    }
)

PROPERTY_TABLES: dict[str, tuple[PropertyTable, ...]] = {
    "motor": (PropertyTable("motor", 65, None, _MOTOR_CURRENT),),
    "safety": (PropertyTable("safety", 61, None, _SAFETY_CURRENT),),
}


def property_table(role: str, vers: int) -> Mapping[str, int]:
    """Property numbers ``{name: id}`` of a ``role`` ("motor" or "safety") puck running firmware
    ``vers``. Raises :class:`UnsupportedFirmwareError` for a version with no known table."""
    tables = PROPERTY_TABLES.get(role)
    if tables is None:
        raise CanProtocolError(f"role must be one of {sorted(PROPERTY_TABLES)}, got {role!r}")
    for table in tables:
        if table.covers(vers):
            return table.props
    known = ", ".join(
        f"{t.vers_min}..{'' if t.vers_max is None else t.vers_max}" for t in tables
    )
    raise UnsupportedFirmwareError(
        f"{role} puck firmware VERS={vers} has no property table (known VERS ranges: {known}); "
        "its property numbers differ between firmware versions, so add a PropertyTable to "
        "hardware/wam/can_protocol.py with the numbers from Barrett's documentation for this "
        "firmware, or update the puck firmware"
    )
