"""The Delsys Trigno Control Utility TCP protocol: commands, replies, the banner, data rows, rates.

Facts (Delsys Trigno Control Utility SDK user guide):

* The command port (50040) speaks ASCII. Every command and every reply ends with ``\\r\\n\\r\\n``.
  Replies are ``OK``, ``INVALID COMMAND``, ``CANNOT COMPLETE`` or the value of a query.
* On connect the server sends a banner first (``Delsys Trigno System Digital Protocol Version
  3.6.0 \\r\\n\\r\\n``). A client that does not read it takes the banner for the reply to its first
  command, and every later reply for the command before it.
* The server may send ``STOPPED`` unprompted (acquisition stopped at the base station).
* The EMG data port (50043) carries rows of 16 float32 little-endian volts, one 64-byte row per
  sample, in frames of ``MAX SAMPLES EMG?`` rows every ``FRAME INTERVAL?`` seconds (0.0135 s):
  27 rows per frame (backwards compatibility + upsampling) = 2000 Hz, 26 (native) = 1925.926 Hz,
  29 (Avanti) = 2148.148 Hz.
* ``SENSOR n STARTINDEX?`` gives a sensor's place in the 16-channel row, which need not equal n.
  This module takes it as 1-based (1..16), as the Trigno SDK numbers sensors; *unverified* on a
  real base station.

Pure functions and small value classes only: no sockets here.
"""

from __future__ import annotations

from core.errors import ConfigurationError, DeviceError

#: Default ports of the Trigno Control Utility.
COMMAND_PORT: int = 50040
LEGACY_EMG_PORT: int = 50041
EMG_PORT: int = 50043
AUX_PORT: int = 50044

#: Every command and reply ends with this.
TERMINATOR: bytes = b"\r\n\r\n"
#: What the banner starts with (the version that follows varies).
BANNER_PREFIX: str = "Delsys Trigno System Digital Protocol Version"
#: The banner of Trigno Control Utility 3.6.0 (note the space before the terminator).
DEFAULT_BANNER: str = "Delsys Trigno System Digital Protocol Version 3.6.0 "

#: Reply words.
REPLY_OK: str = "OK"
REPLY_INVALID: str = "INVALID COMMAND"
REPLY_CANNOT: str = "CANNOT COMPLETE"
MSG_STOPPED: str = "STOPPED"

#: Data stream layout: 16 channels of float32 little endian, 64 bytes per row.
EMG_CHANNELS: int = 16
BYTES_PER_VALUE: int = 4
ROW_BYTES: int = EMG_CHANNELS * BYTES_PER_VALUE
DATA_DTYPE: str = "<f4"

#: Frame interval (s) and EMG samples per frame of the three known modes.
FRAME_INTERVAL_S: float = 0.0135
SAMPLES_PER_FRAME: dict[str, int] = {"bc-upsample": 27, "native": 26, "avanti": 29}

#: Sensor slots on a Trigno base station.
MIN_SLOT: int = 1
MAX_SLOT: int = 16

#: Longest reply accepted before the stream is declared garbage (bytes).
MAX_REPLY_BYTES: int = 4096


class TrignoProtocolError(DeviceError):
    """The Trigno server said something the protocol does not allow (malformed or refused reply)."""


class TrignoParameterError(ConfigurationError, ValueError):
    """A Trigno parameter (slot, port, rate, command text) is out of range."""


def validate_slot(slot: object, name: str = "slot") -> int:
    """Check a sensor slot number: an int in 1..16. Returns it."""
    if isinstance(slot, bool) or not isinstance(slot, int):
        raise TrignoParameterError(
            f"{name} must be an int sensor slot in {MIN_SLOT}..{MAX_SLOT}, got {slot!r}"
        )
    if not MIN_SLOT <= slot <= MAX_SLOT:
        raise TrignoParameterError(
            f"{name} must be a sensor slot in {MIN_SLOT}..{MAX_SLOT}, got {slot}"
        )
    return slot


def validate_port(port: object, name: str, allow_zero: bool = False) -> int:
    """Check a TCP port number (1..65535, or 0 = let the OS choose when ``allow_zero``)."""
    low = 0 if allow_zero else 1
    if isinstance(port, bool) or not isinstance(port, int) or not low <= port <= 65535:
        raise TrignoParameterError(f"{name} must be an int TCP port in {low}..65535, got {port!r}")
    return port


def format_command(command: str) -> bytes:
    """The bytes to send for one command: ASCII text followed by ``\\r\\n\\r\\n``.

    The text must be non-empty printable ASCII without CR/LF (a line break inside a command
    would split it into two on the server).
    """
    if not isinstance(command, str):
        raise TrignoParameterError(f"command must be a str, got {type(command).__name__}")
    text = command.strip()
    if not text:
        raise TrignoParameterError("command must not be empty")
    if not text.isascii() or not text.isprintable():
        raise TrignoParameterError(
            f"command must be printable ASCII without line breaks, got {command!r}"
        )
    return text.encode("ascii") + TERMINATOR


def format_reply(reply: str) -> bytes:
    """The bytes a server sends for one reply (used by the simulator)."""
    return reply.encode("ascii") + TERMINATOR


def is_banner(message: str) -> bool:
    """True when ``message`` is the connection banner."""
    return message.startswith(BANNER_PREFIX)


class MessageSplitter:
    """Splits a TCP byte stream of ``\\r\\n\\r\\n``-terminated messages into whole messages.

    ``feed(data)`` returns the messages completed by ``data`` (decoded, surrounding whitespace
    stripped); an unfinished message stays buffered. A message longer than ``max_bytes`` without a
    terminator raises :class:`TrignoProtocolError` (the peer is not a Trigno server).
    """

    def __init__(self, max_bytes: int = MAX_REPLY_BYTES) -> None:
        self._buf = bytearray()
        self._max_bytes = max_bytes

    @property
    def pending_bytes(self) -> int:
        """Bytes of an unfinished message held back."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> list[str]:
        self._buf += data
        out: list[str] = []
        while True:
            end = self._buf.find(TERMINATOR)
            if end < 0:
                break
            raw = bytes(self._buf[:end])
            del self._buf[: end + len(TERMINATOR)]
            try:
                text = raw.decode("ascii")
            except UnicodeDecodeError as exc:
                raise TrignoProtocolError(
                    f"the Trigno server sent a non-ASCII message {raw[:80]!r}"
                ) from exc
            out.append(text.strip())
        if len(self._buf) > self._max_bytes:
            head = bytes(self._buf[:80])
            raise TrignoProtocolError(
                f"the Trigno server sent {len(self._buf)} bytes without a \\r\\n\\r\\n terminator "
                f"(starting {head!r}); is this a Trigno Control Utility?"
            )
        return out


def _refused(command: str, reply: str) -> TrignoProtocolError:
    return TrignoProtocolError(f"the Trigno server answered {reply!r} to {command!r}")


def expect_ok(command: str, reply: str) -> None:
    """Check the reply to a setting command is ``OK``; else raise naming the command and reply."""
    if reply.upper() != REPLY_OK:
        raise _refused(command, reply)


def _check_not_refused(command: str, reply: str) -> None:
    if reply.upper() in (REPLY_INVALID, REPLY_CANNOT) or is_banner(reply):
        raise _refused(command, reply)


def parse_yes_no(command: str, reply: str) -> bool:
    """Parse a ``YES``/``NO`` reply (e.g. to ``SENSOR n PAIRED?``)."""
    _check_not_refused(command, reply)
    word = reply.upper()
    if word == "YES":
        return True
    if word == "NO":
        return False
    raise TrignoProtocolError(
        f"the Trigno server answered {reply!r} to {command!r}; expected YES or NO"
    )


def parse_int(command: str, reply: str) -> int:
    """Parse an integer reply (e.g. to ``MAX SAMPLES EMG?``)."""
    _check_not_refused(command, reply)
    try:
        return int(reply)
    except ValueError:
        raise TrignoProtocolError(
            f"the Trigno server answered {reply!r} to {command!r}; expected an integer"
        ) from None


def parse_float(command: str, reply: str) -> float:
    """Parse a decimal reply (e.g. ``0.0135`` to ``FRAME INTERVAL?``)."""
    _check_not_refused(command, reply)
    try:
        value = float(reply)
    except ValueError:
        raise TrignoProtocolError(
            f"the Trigno server answered {reply!r} to {command!r}; expected a number"
        ) from None
    if value != value or value in (float("inf"), float("-inf")):
        raise TrignoProtocolError(
            f"the Trigno server answered {reply!r} to {command!r}; expected a finite number"
        )
    return value


def compute_rate_hz(max_samples_emg: int, frame_interval_s: float) -> float:
    """EMG sample rate (Hz) = samples per frame / frame interval.

    27 / 0.0135 s = 2000 Hz; 26 / 0.0135 s = 1925.926 Hz; 29 / 0.0135 s = 2148.148 Hz.
    """
    if isinstance(max_samples_emg, bool) or not isinstance(max_samples_emg, int):
        raise TrignoProtocolError(f"MAX SAMPLES EMG must be an integer, got {max_samples_emg!r}")
    if max_samples_emg <= 0:
        raise TrignoProtocolError(
            f"MAX SAMPLES EMG must be a positive number of samples per frame, got {max_samples_emg}"
        )
    if not frame_interval_s > 0.0 or frame_interval_s > 1.0:
        raise TrignoProtocolError(f"FRAME INTERVAL must be in (0, 1] s, got {frame_interval_s!r}")
    return max_samples_emg / frame_interval_s


def rates_match(rate_a_hz: float, rate_b_hz: float, tolerance_hz: float = 0.01) -> bool:
    """True when two sample rates agree within ``tolerance_hz`` (default 0.01 Hz)."""
    return abs(rate_a_hz - rate_b_hz) <= tolerance_hz


# Command text. Kept as functions so the client and the simulator agree on the spelling.
def cmd_backwards_compatibility(on: bool) -> str:
    return f"BACKWARDS COMPATIBILITY {'ON' if on else 'OFF'}"


def cmd_upsample(on: bool) -> str:
    return f"UPSAMPLE {'ON' if on else 'OFF'}"


def cmd_sensor_paired(slot: int) -> str:
    return f"SENSOR {validate_slot(slot)} PAIRED?"


def cmd_sensor_type(slot: int) -> str:
    return f"SENSOR {validate_slot(slot)} TYPE?"


def cmd_sensor_start_index(slot: int) -> str:
    return f"SENSOR {validate_slot(slot)} STARTINDEX?"


def cmd_sensor_channel_rate(slot: int, channel: int = 1) -> str:
    return f"SENSOR {validate_slot(slot)} CHANNEL {channel} RATE?"


CMD_START: str = "START"
CMD_STOP: str = "STOP"
CMD_QUIT: str = "QUIT"
CMD_FRAME_INTERVAL: str = "FRAME INTERVAL?"
CMD_MAX_SAMPLES_EMG: str = "MAX SAMPLES EMG?"
