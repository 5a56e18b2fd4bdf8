"""Serial protocol v2 between the board and board-io (docs/serial-protocol.md).

COBS framing with a 0x00 delimiter, a CRC-16/CCITT-FALSE on every frame and a
per-sender sequence number. Pure code: no I/O, so the sim-board, board-io, tests
and fuzzers share one codec.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, field

PROTOCOL_VERSION = 2
MAX_ENCODED_LEN = 64
DUTY_FULL = 10000  # 0.01 % units

T_HELLO = 0x01
T_SENSORS = 0x02
T_STATUS = 0x03
T_DUTY = 0x10
T_CONFIG = 0x11
T_HELLO_REQ = 0x12
T_CLEAR = 0x13

BOARD_SIM = 0
BOARD_FCB = 1
BOARD_FCB_SIMAVR = 2

FLAG_WATCHDOG_VENTED = 0x01
FLAG_ACTIVE = 0x02
FLAG_TRIPPED = 0x04  # a limit trip is latched on at least one finger (STATUS `trip`)

# per-finger trip reasons in STATUS, latched on the board until CLEAR
TRIP_PRESSURE = 0x01
TRIP_ON_TIME = 0x02
TRIP_NAMES = {TRIP_PRESSURE: "over_pressure", TRIP_ON_TIME: "on_time"}


def trip_reasons(bits: int) -> list[str]:
    """STATUS trip bits -> names, e.g. 0x03 -> ['over_pressure', 'on_time']."""
    return [name for bit, name in TRIP_NAMES.items() if bits & bit]


class ProtocolError(ValueError):
    """A frame that cannot be decoded; `kind` names the counter it goes to."""

    def __init__(self, kind: str, detail: str):
        super().__init__(f"{kind}: {detail}")
        self.kind = kind


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (check value 0x29B1), in C via binascii."""
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: the output holds no 0x00 byte.

    Block by block (`bytes.split` at the zeros) rather than byte by byte: board-io encodes three DUTY
    frames per sensor frame and the sim-board one SENSORS frame (4 -> ~1 µs a frame). The bytes are those
    of the byte loop it replaced, a full 254-byte block followed by an empty one included
    (tests/test_protocol.py)."""
    out = bytearray()
    for block in data.split(b"\x00"):
        while len(block) >= 0xFE:
            out.append(0xFF)
            out += block[:0xFE]
            block = block[0xFE:]
        out.append(len(block) + 1)
        out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    if 0 in data:
        raise ProtocolError("cobs", "zero byte inside frame")
    out = bytearray()
    idx = 0
    n = len(data)
    while idx < n:
        code = data[idx]
        if code == 0:
            raise ProtocolError("cobs", "zero byte inside frame")
        end = idx + code
        if end > n:
            raise ProtocolError("cobs", "block runs past end of frame")
        out += data[idx + 1 : end]
        idx = end
        if code != 0xFF and idx < n:
            out.append(0)
    return bytes(out)


# ----------------------------------------------------------------- messages


@dataclass(frozen=True)
class BoardLimits:
    """The limits a board enforces by itself (v2 HELLO); board-io compares them with the hand config."""

    watchdog_ms: int
    max_duty: int  # 0.01 % units
    max_on_ms: int
    pressure_trip_adc: int
    pressure_trip_samples: int  # checks in a row, one every 10 ms

    @classmethod
    def from_config(cls, limits) -> BoardLimits:
        """The limits a board must report for a hand config's `[limits]` section."""
        return cls(int(round(limits.board_watchdog_ms)), duty_pct_to_wire(limits.max_duty_pct),
                   int(round(limits.max_on_s * 1000.0)), int(limits.pressure_trip_adc),
                   int(limits.pressure_trip_samples))

    def differences(self, other: BoardLimits) -> list[str]:
        """Fields that differ, as 'name board=X config=Y' (self is the board)."""
        return [f"{k} board={getattr(self, k)} config={getattr(other, k)}"
                for k in self.__dataclass_fields__ if getattr(self, k) != getattr(other, k)]


# deploy/firmware/src/limits.h defaults = deploy/hands/*.toml [limits]
SHIPPED_LIMITS = BoardLimits(watchdog_ms=200, max_duty=8500, max_on_ms=600_000, pressure_trip_adc=1020,
                             pressure_trip_samples=10)


@dataclass(frozen=True)
class Hello:
    protocol_version: int
    n_fingers: int
    sensor_rate_hz: int
    board_kind: int
    firmware: str
    limits: BoardLimits = SHIPPED_LIMITS

    TYPE = T_HELLO


@dataclass(frozen=True)
class Sensors:
    board_us: int
    flex_adc: tuple[int, ...]
    fsr_adc: tuple[int, ...]
    pressure_adc: tuple[int, ...]

    TYPE = T_SENSORS


@dataclass(frozen=True)
class Status:
    board_us: int
    flags: int
    watchdog_trips: int
    rx_good: int
    rx_bad: int
    duty: tuple[int, ...]  # 0.01 % units, as applied
    trip: tuple[int, ...] = ()  # per finger: TRIP_* bits latched until CLEAR

    TYPE = T_STATUS

    def __post_init__(self):
        if not self.trip:
            object.__setattr__(self, "trip", (0,) * len(self.duty))

    @property
    def watchdog_vented(self) -> bool:
        return bool(self.flags & FLAG_WATCHDOG_VENTED)


@dataclass(frozen=True)
class Duty:
    duty: tuple[int, ...]  # 0.01 % units

    TYPE = T_DUTY


@dataclass(frozen=True)
class Config:
    sensor_rate_hz: int

    TYPE = T_CONFIG


@dataclass(frozen=True)
class HelloReq:
    TYPE = T_HELLO_REQ


@dataclass(frozen=True)
class Clear:
    """Clear the latched limit trips of the fingers in `mask` (bit i-1 = finger i)."""

    mask: int

    TYPE = T_CLEAR


Message = Hello | Sensors | Status | Duty | Config | HelloReq | Clear

_HELLO_FMT = "<BBHB8sHHIHB"


def _payload(msg: Message) -> bytes:
    if isinstance(msg, Sensors):
        n = len(msg.flex_adc)
        if not (len(msg.fsr_adc) == len(msg.pressure_adc) == n):
            raise ValueError("Sensors: channel tuples differ in length")
        vals = []
        for i in range(n):
            vals += (msg.flex_adc[i], msg.fsr_adc[i], msg.pressure_adc[i])
        return struct.pack(f"<I{3 * n}H", msg.board_us & 0xFFFFFFFF, *vals)
    if isinstance(msg, Duty):
        for d in msg.duty:
            if not 0 <= d <= DUTY_FULL:
                raise ValueError(f"Duty: {d} outside 0..{DUTY_FULL}")
        return struct.pack(f"<{len(msg.duty)}H", *msg.duty)
    if isinstance(msg, Status):
        if len(msg.trip) != len(msg.duty):
            raise ValueError("Status: trip and duty differ in length")
        return struct.pack(
            f"<IBHHH{len(msg.duty)}H{len(msg.trip)}B",
            msg.board_us & 0xFFFFFFFF,
            msg.flags,
            msg.watchdog_trips & 0xFFFF,
            msg.rx_good & 0xFFFF,
            msg.rx_bad & 0xFFFF,
            *msg.duty,
            *msg.trip,
        )
    if isinstance(msg, Hello):
        fw = msg.firmware.encode("ascii", "replace")[:8].ljust(8, b"\x00")
        lim = msg.limits
        return struct.pack(_HELLO_FMT, msg.protocol_version, msg.n_fingers, msg.sensor_rate_hz, msg.board_kind, fw,
                           lim.watchdog_ms, lim.max_duty, lim.max_on_ms, lim.pressure_trip_adc,
                           lim.pressure_trip_samples)
    if isinstance(msg, Clear):
        if not 0 <= msg.mask <= 0xFF:
            raise ValueError(f"Clear: mask {msg.mask} outside 0..255")
        return struct.pack("<B", msg.mask)
    if isinstance(msg, Config):
        return struct.pack("<H", msg.sensor_rate_hz)
    if isinstance(msg, HelloReq):
        return b""
    raise TypeError(f"not a protocol message: {msg!r}")


def encode_frame(msg: Message, seq: int) -> bytes:
    """Message -> bytes on the wire (COBS frame plus 0x00 delimiter)."""
    raw = struct.pack("<BH", msg.TYPE, seq & 0xFFFF) + _payload(msg)
    raw += struct.pack("<H", crc16(raw))
    return cobs_encode(raw) + b"\x00"


_LAYOUTS: dict[int, tuple[dict[int, int], struct.Struct, struct.Struct]] = {}


def _layout(n: int) -> tuple[dict[int, int], struct.Struct, struct.Struct]:
    """Payload size per frame type, and the SENSORS and DUTY layouts, for n fingers: made once per n (the
    reader decodes every frame; a dict and two format strings per frame were a fifth of the decode)."""
    lay = _LAYOUTS.get(n)
    if lay is None:
        sizes = {T_HELLO: 24, T_SENSORS: 4 + 6 * n, T_STATUS: 11 + 3 * n, T_DUTY: 2 * n, T_CONFIG: 2,
                 T_HELLO_REQ: 0, T_CLEAR: 1}
        lay = _LAYOUTS[n] = (sizes, struct.Struct(f"<I{3 * n}H"), struct.Struct(f"<{n}H"))
    return lay


def decode_raw(raw: bytes, n_fingers: int) -> tuple[int, Message]:
    """Un-COBSed frame -> (seq, message). Raises ProtocolError."""
    if len(raw) < 5:
        raise ProtocolError("length", f"frame of {len(raw)} bytes is shorter than 5")
    (crc,) = struct.unpack_from("<H", raw, len(raw) - 2)
    if crc16(raw[:-2]) != crc:
        raise ProtocolError("crc", "checksum mismatch")
    typ, seq = struct.unpack_from("<BH", raw, 0)
    body = raw[3:-2]
    n = n_fingers
    sizes, sensors_st, duty_st = _layout(n)
    expected = sizes.get(typ)
    if expected is None:
        raise ProtocolError("type", f"unknown frame type 0x{typ:02x}")
    if len(body) != expected:
        raise ProtocolError("length", f"type 0x{typ:02x} wants {expected} payload bytes, got {len(body)}")
    if typ == T_SENSORS:
        vals = sensors_st.unpack(body)
        ch = vals[1:]
        return seq, Sensors(vals[0], tuple(ch[0::3]), tuple(ch[1::3]), tuple(ch[2::3]))
    if typ == T_DUTY:
        duty = duty_st.unpack(body)
        if any(d > DUTY_FULL for d in duty):
            raise ProtocolError("range", f"duty above {DUTY_FULL}: {duty}")
        return seq, Duty(duty)
    if typ == T_STATUS:
        vals = struct.unpack(f"<IBHHH{n}H{n}B", body)
        duty = vals[5 : 5 + n]
        if any(d > DUTY_FULL for d in duty):
            raise ProtocolError("range", f"status duty above {DUTY_FULL}: {duty}")
        return seq, Status(vals[0], vals[1], vals[2], vals[3], vals[4], tuple(duty), tuple(vals[5 + n :]))
    if typ == T_HELLO:
        pv, nf, rate, kind, fw, wd, mx, on_ms, p_adc, p_n = struct.unpack(_HELLO_FMT, body)
        fw = fw.rstrip(b"\x00").decode("ascii", "replace")
        return seq, Hello(pv, nf, rate, kind, fw, BoardLimits(wd, mx, on_ms, p_adc, p_n))
    if typ == T_CLEAR:
        (mask,) = struct.unpack("<B", body)
        if mask >> n:
            raise ProtocolError("range", f"clear mask 0x{mask:02x} names a finger above {n}")
        return seq, Clear(mask)
    if typ == T_CONFIG:
        (rate,) = struct.unpack("<H", body)
        if not 1 <= rate <= 2000:
            raise ProtocolError("range", f"sensor rate {rate} outside 1..2000 Hz")
        return seq, Config(rate)
    return seq, HelloReq()


@dataclass
class DecoderCounters:
    frames_good: int = 0
    frames_bad: int = 0
    bytes_dropped: int = 0
    by_kind: dict[str, int] = field(default_factory=dict)


class FrameDecoder:
    """Streaming decoder: feed arbitrary byte chunks, get whole messages back.

    Survives garbage, truncation and bit flips: a bad frame is counted and the
    decoder resynchronises on the next 0x00 delimiter.
    """

    def __init__(self, n_fingers: int):
        self.n_fingers = n_fingers
        self._buf = bytearray()
        self._overflow = False
        self.counters = DecoderCounters()
        self.last_error: str | None = None

    def _bad(self, kind: str, detail: str) -> None:
        c = self.counters
        c.frames_bad += 1
        c.by_kind[kind] = c.by_kind.get(kind, 0) + 1
        self.last_error = f"{kind}: {detail}"

    def feed(self, data: bytes) -> list[tuple[int, Message]]:
        out: list[tuple[int, Message]] = []
        start = 0
        while True:
            z = data.find(b"\x00", start)
            if z < 0:
                chunk = data[start:]
                if not self._overflow:
                    self._buf += chunk
                    if len(self._buf) > MAX_ENCODED_LEN:
                        self.counters.bytes_dropped += len(self._buf)
                        self._buf.clear()
                        self._overflow = True
                        self._bad("overlong", f"no delimiter within {MAX_ENCODED_LEN} bytes")
                else:
                    self.counters.bytes_dropped += len(chunk)
                return out
            chunk = data[start:z]
            start = z + 1
            if self._overflow:
                self.counters.bytes_dropped += len(chunk)
                self._overflow = False
                self._buf.clear()
                continue
            self._buf += chunk
            enc = bytes(self._buf)
            self._buf.clear()
            if not enc:
                continue  # empty frame: resync marker
            if len(enc) > MAX_ENCODED_LEN:
                self.counters.bytes_dropped += len(enc)
                self._bad("overlong", f"{len(enc)} encoded bytes")
                continue
            try:
                out.append(decode_raw(cobs_decode(enc), self.n_fingers))
                self.counters.frames_good += 1
            except ProtocolError as e:
                self.counters.bytes_dropped += len(enc)
                self._bad(e.kind, str(e))
            except struct.error as e:  # defensive: never let a frame crash the reader
                self.counters.bytes_dropped += len(enc)
                self._bad("struct", str(e))


def duty_pct_to_wire(duty_pct: float) -> int:
    """0..100 % -> 0..10000, rounded; NaN and out-of-range are clamped to safe values."""
    if not duty_pct == duty_pct or duty_pct <= 0.0:  # NaN or <= 0 -> vented
        return 0
    if duty_pct >= 100.0:
        return DUTY_FULL
    return int(round(duty_pct * 100.0))
