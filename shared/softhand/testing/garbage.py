"""Seeded bad input: bus payloads that must be rejected, and mangled serial byte streams.

Shared by tests/test_fuzz_decoders.py (the fast run), tests/reliability/test_flood.py (live
services) and `tools/reliability.py fuzz` (>= 100,000 inputs per decoder).
"""

from __future__ import annotations

import math
import random

import msgpack

from softhand import protocol as P
from softhand.contract import (
    ALL_MESSAGES,
    SCHEMA_VERSION,
    FingerCmd,
    FingerDuty,
    FingerState,
    SensorFrame,
    SimAction,
    SimScene,
)

WEIRD = [None, True, False, 0, -1, 1, 2**63, -(2**63), 2**64 - 1, 1.5, -0.0, float("nan"), float("inf"),
         float("-inf"), 1e308, -1e308, "", "x" * 300, "idle", "force", "\u00e9\U0001F600", b"\x00\xff", [], [1, 2, 3],
         [float("nan")] * 3, [0] * 300, {}, {"a": 1}, {1: 2}]


def valid_sample(cls) -> dict:
    """A valid payload dict of cls (then mutated into an invalid one)."""
    d = {"v": SCHEMA_VERSION}
    for name, spec in cls.SPEC.items():
        k = spec.kind
        if k == "int":
            d[name] = int(spec.lo if spec.lo is not None else 0)
        elif k == "float":
            d[name] = float(spec.lo if spec.lo is not None else 0.0)
        elif k == "bool":
            d[name] = False
        elif k == "str":
            d[name] = spec.choices[0] if spec.choices else ""
        elif k in ("ints", "floats"):
            n = spec.length or 1
            v = spec.lo if spec.lo is not None else 0
            d[name] = [int(v) if k == "ints" else float(v)] * n
        elif k == "map":
            d[name] = {"bad_msgs": 0}
    if cls.__name__ == "CalibrationModel":
        d.update(degree=0, coeffs=[0.0], bic=[0.0], bend_min_deg=0.0, bend_max_deg=1.0, coeffs_unloading=None,
                 fsr_exponent=1.0)
    if cls is FingerCmd:
        d.update(mode="idle")
    return d


def _mutate_value(rng: random.Random, spec, v):
    choice = rng.randrange(8)
    if choice == 0:
        return rng.choice(WEIRD)
    if choice == 1 and spec.hi is not None:  # just out of range
        return (int(spec.hi) + 1) if spec.kind in ("int", "ints") else spec.hi * (1 + 1e-9) + 1e-9
    if choice == 2 and spec.lo is not None:
        return (int(spec.lo) - 1) if spec.kind in ("int", "ints") else spec.lo - 1e-6 - abs(spec.lo) * 1e-9
    if choice == 3:
        return [rng.choice(WEIRD) for _ in range(rng.randrange(0, 6))]
    if choice == 4 and spec.kind in ("ints", "floats"):
        return list(v or []) + [0] * rng.randrange(1, 400)  # huge / wrong-length arrays (v nil: optional)
    if choice == 5:
        return rng.choice([float("nan"), float("inf"), -float("inf")])
    if choice == 6:
        return "".join(chr(rng.randrange(32, 0x2FFF)) for _ in range(rng.randrange(0, 400)))
    return rng.getrandbits(70) - 2**69


def mutated(rng: random.Random, cls) -> dict | bytes:
    """A payload derived from a valid cls payload: one or more fields broken, or structure broken."""
    d = valid_sample(cls)
    kind = rng.randrange(10)
    if kind == 0:  # unknown / missing version
        d["v"] = rng.choice([0, 2, 255, -1, "1", 1.0, None, True, 2**40])
        return d
    if kind == 1:  # a required field missing or nil
        req = [n for n, s in cls.SPEC.items() if not s.optional]
        if req:
            n = rng.choice(req)
            if rng.random() < 0.5:
                d.pop(n)
            else:
                d[n] = None
        else:
            d["v"] = 3
        return d
    if kind == 2:  # not a map
        return rng.choice([[d], 1, "x", None, 1.5, [], True])
    if kind == 3:  # huge payload
        d["junk"] = "j" * rng.randrange(16400, 40000)
        return d
    names = list(cls.SPEC)
    for n in rng.sample(names, k=min(len(names), rng.randrange(1, 4))):
        d[n] = _mutate_value(rng, cls.SPEC[n], d[n])
    return d


def pack(obj) -> bytes:
    try:
        return msgpack.packb(obj, use_bin_type=True)
    except (OverflowError, TypeError, ValueError):
        return msgpack.packb({"v": 99}, use_bin_type=True)


def random_bytes(rng: random.Random, max_len: int = 300) -> bytes:
    n = rng.choice([0, 1, 2, 5, 17, rng.randrange(0, max_len)])
    return bytes(rng.getrandbits(8) for _ in range(n))


def random_msgpack(rng: random.Random, depth: int = 0):
    k = rng.randrange(9 if depth < 3 else 6)
    if k == 0:
        return None
    if k == 1:
        return rng.random() < 0.5
    if k == 2:
        return rng.getrandbits(64) - 2**63
    if k == 3:
        return rng.choice([rng.random() * 10 ** rng.randrange(-5, 300), float("nan"), float("inf")])
    if k == 4:
        return "".join(chr(rng.randrange(32, 0x7FF)) for _ in range(rng.randrange(0, 20)))
    if k == 5:
        return bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 10)))
    if k == 6:
        return [random_msgpack(rng, depth + 1) for _ in range(rng.randrange(0, 5))]
    keys = ["v", "seq", "t_ns", "finger", "mode", "duty_pct", "target_n", "object", "action", "x"]
    return {rng.choice(keys) if rng.random() < 0.8 else random_msgpack(rng, 3): random_msgpack(rng, depth + 1)
            for _ in range(rng.randrange(0, 6))}


def bus_payload(rng: random.Random, cls) -> bytes:
    """One input for cls.decode: random bytes, random msgpack, or a mutated valid payload."""
    k = rng.randrange(10)
    if k == 0:
        return random_bytes(rng)
    if k == 1:
        d = random_msgpack(rng)
        if isinstance(d, dict) and rng.random() < 0.5:
            d["v"] = 1
        return pack(d)
    if k == 2:  # truncated valid payload
        b = pack(valid_sample(cls))
        return b[: rng.randrange(0, max(1, len(b)))]
    return pack(mutated(rng, cls))


def bad_payload(rng: random.Random, cls, finger: int | None = None, tries: int = 50) -> bytes:
    """A payload that cls.decode rejects (or, on a finger key, one that names another finger)."""
    from softhand.contract import ContractError

    for _ in range(tries):
        if finger is not None and cls in (FingerState, FingerDuty) and rng.random() < 0.15:
            d = valid_sample(cls)
            d["finger"] = rng.choice([f for f in (1, 2, 3) if f != finger])
            if cls is FingerDuty:
                d["duty_pct"] = 80.0  # would open the valve if it were ever applied
            return pack(d)
        b = bus_payload(rng, cls)
        try:
            cls.decode(b)
        except ContractError:
            return b
    return b"\xc1"  # never valid msgpack


FLOOD_CLASSES = {"board/sensors": SensorFrame, "sim/scene": SimScene, "sim/action": SimAction}


# ------------------------------------------------------------------ serial


def valid_frames(rng: random.Random, n: int = 3) -> list[bytes]:
    msgs = [P.Hello(P.PROTOCOL_VERSION, n, 60, 0, "sim-1.0"), P.Clear(rng.randrange(1 << n)),
            P.Sensors(rng.getrandbits(32), tuple(rng.randrange(1024) for _ in range(n)),
                      tuple(rng.randrange(1024) for _ in range(n)), tuple(rng.randrange(1024) for _ in range(n))),
            P.Status(rng.getrandbits(32), rng.getrandbits(8), rng.getrandbits(16), rng.getrandbits(16),
                     rng.getrandbits(16), tuple(rng.randrange(10001) for _ in range(n)),
                     tuple(rng.getrandbits(8) for _ in range(n))),
            P.Duty(tuple(rng.randrange(10001) for _ in range(n))), P.Config(rng.randrange(1, 2001)), P.HelloReq()]
    return [P.encode_frame(m, rng.getrandbits(16)) for m in msgs]


def crc_frame(raw: bytes) -> bytes:
    """COBS(raw + valid CRC) + 0x00: a frame whose checksum is right whatever its length or type."""
    return P.cobs_encode(raw + P.crc16(raw).to_bytes(2, "little")) + b"\x00"


def serial_stream(rng: random.Random, n: int = 3) -> bytes:
    """A byte stream: valid frames mixed with random, truncated, bit-flipped and valid-CRC-wrong-length ones."""
    out = bytearray()
    for _ in range(rng.randrange(1, 8)):
        k = rng.randrange(7)
        f = rng.choice(valid_frames(rng, n))
        if k == 0:
            out += f
        elif k == 1:
            out += random_bytes(rng, 200)
        elif k == 2:  # truncated
            out += f[: rng.randrange(0, len(f))]
        elif k == 3:  # bit flips
            b = bytearray(f)
            for _ in range(rng.randrange(1, 4)):
                j = rng.randrange(len(b))
                b[j] ^= 1 << rng.randrange(8)
            out += b
        elif k == 4:  # valid CRC, wrong length for the type (or unknown type)
            typ = rng.choice([P.T_HELLO, P.T_SENSORS, P.T_STATUS, P.T_DUTY, P.T_CONFIG, P.T_HELLO_REQ,
                              rng.getrandbits(8)])
            raw = bytes([typ]) + rng.getrandbits(16).to_bytes(2, "little") + random_bytes(rng, 60)
            out += crc_frame(raw)
        elif k == 5:  # valid CRC, right length, out-of-range values (duty > 10000, rate 0)
            typ = rng.choice([P.T_DUTY, P.T_CONFIG])
            body = (bytes(rng.getrandbits(8) for _ in range(2 * n)) if typ == P.T_DUTY
                    else rng.choice([0, 2001, 65535]).to_bytes(2, "little"))
            out += crc_frame(bytes([typ]) + b"\x01\x00" + body)
        else:  # overlong run without delimiter
            out += bytes(rng.randrange(1, 256) for _ in range(rng.randrange(60, 300)))
    return bytes(out)


def all_message_classes():
    return ALL_MESSAGES


assert math.isnan(float("nan"))
