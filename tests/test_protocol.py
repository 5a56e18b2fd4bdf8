"""Serial protocol v2 (docs/serial-protocol.md): codec round trips, COBS, and a decoder that never breaks."""

from __future__ import annotations

import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from softhand import protocol as p

N = 3
MESSAGES = [
    p.Hello(2, 3, 60, p.BOARD_SIM, "sim-0.1"),
    p.Hello(2, 3, 2000, p.BOARD_FCB, "12345678", p.BoardLimits(65535, 10000, 0xFFFFFFFF, 1023, 255)),
    p.Sensors(0xFFFFFFFF, (0, 1023, 5), (1, 2, 3), (1023, 0, 512)),
    p.Sensors(0, (0, 0, 0), (0, 0, 0), (0, 0, 0)),  # many zero bytes: COBS must stuff them
    p.Status(123, p.FLAG_WATCHDOG_VENTED | p.FLAG_ACTIVE, 65535, 1, 2, (0, 5000, 10000)),
    p.Status(1, p.FLAG_TRIPPED, 0, 0, 0, (0, 0, 0), (p.TRIP_PRESSURE, 0, p.TRIP_PRESSURE | p.TRIP_ON_TIME)),
    p.Clear(0b101),
    p.Clear(0),
    p.Duty((0, 5000, 10000)),
    p.Duty((0, 0, 0)),
    p.Config(1),
    p.Config(2000),
    p.HelloReq(),
]


def test_crc_check_value():
    assert p.crc16(b"123456789") == 0x29B1


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
@pytest.mark.parametrize("seq", [0, 1, 0xFFFF])
def test_round_trip_every_type(msg, seq):
    wire = p.encode_frame(msg, seq)
    assert wire.endswith(b"\x00") and b"\x00" not in wire[:-1]
    assert len(wire) <= p.MAX_ENCODED_LEN + 1
    assert p.decode_raw(p.cobs_decode(wire[:-1]), N) == (seq, msg)
    dec = p.FrameDecoder(N)
    assert dec.feed(wire) == [(seq, msg)]
    assert dec.counters.frames_good == 1 and dec.counters.frames_bad == 0


def test_seq_wraps_in_16_bits():
    assert p.FrameDecoder(N).feed(p.encode_frame(p.HelloReq(), 0x1_0005)) == [(5, p.HelloReq())]


def test_doc_example_bytes():
    raw = bytes.fromhex("10 07 00 88 13 00 00 d2 04")
    wire = p.encode_frame(p.Duty((5000, 0, 1234)), 7)
    assert p.cobs_decode(wire[:-1])[:-2] == raw


def test_firmware_string_is_padded_and_cut():
    wire = p.encode_frame(p.Hello(2, 3, 60, 0, "a-very-long-name"), 0)
    assert p.FrameDecoder(N).feed(wire)[0][1].firmware == "a-very-l"


def test_clear_for_a_finger_the_board_lacks_is_rejected():
    raw = struct.pack("<BHB", p.T_CLEAR, 1, 0b1000)
    raw += struct.pack("<H", p.crc16(raw))
    dec = p.FrameDecoder(N)
    assert dec.feed(p.cobs_encode(raw) + b"\x00") == []
    assert dec.counters.by_kind == {"range": 1}


def test_board_limits_from_config_match_the_shipped_firmware():
    from softhand.config import DEPLOY_DIR, load_hand

    for hand in ("sim.toml", "fcb.toml"):
        cfg = load_hand(DEPLOY_DIR / "hands" / hand)
        assert p.BoardLimits.from_config(cfg.limits) == p.SHIPPED_LIMITS, hand
    other = p.BoardLimits(250, 8500, 600_000, 1000, 10)
    assert p.SHIPPED_LIMITS.differences(other) == ["watchdog_ms board=200 config=250",
                                                   "pressure_trip_adc board=1020 config=1000"]


def test_trip_reasons():
    assert p.trip_reasons(0) == []
    assert p.trip_reasons(p.TRIP_PRESSURE | p.TRIP_ON_TIME) == ["over_pressure", "on_time"]


# ------------------------------------------------------------------ COBS


@pytest.mark.parametrize("data", [b"", b"\x00", b"\x00\x00", b"\x11\x00\x00", b"\x11\x22\x00\x33",
                                  bytes(range(1, 255)), bytes(range(1, 256)), b"\x01" * 254, b"\x01" * 255,
                                  b"\x01" * 256, b"\x01" * 254 + b"\x00", b"\x00" * 300, b"\xff" * 600])
def test_cobs_edge_cases(data):
    enc = p.cobs_encode(data)
    assert b"\x00" not in enc
    assert p.cobs_decode(enc) == data
    assert len(enc) <= len(data) + 1 + len(data) // 254


def test_cobs_known_vectors():  # from the COBS paper / Wikipedia
    assert p.cobs_encode(b"\x00") == b"\x01\x01"
    assert p.cobs_encode(b"\x00\x00") == b"\x01\x01\x01"
    assert p.cobs_encode(b"\x11\x22\x00\x33") == b"\x03\x11\x22\x02\x33"
    assert p.cobs_encode(b"\x11\x00\x00\x00") == b"\x02\x11\x01\x01\x01"
    # 254 non-zero bytes: the canonical encoding is FF + data; this encoder adds a harmless
    # empty trailing block (01). Both decode to the same bytes, so either side may use either.
    canonical = b"\xff" + bytes(range(1, 255))
    assert p.cobs_encode(bytes(range(1, 255))) in (canonical, canonical + b"\x01")
    assert p.cobs_decode(canonical) == p.cobs_decode(canonical + b"\x01") == bytes(range(1, 255))


@given(st.binary(max_size=600))
def test_cobs_round_trip_any_bytes(data):
    enc = p.cobs_encode(data)
    assert b"\x00" not in enc and p.cobs_decode(enc) == data


@pytest.mark.parametrize("bad", [b"\x00", b"\x00\x11", b"\x02\x11\x00", b"\x05\x11\x22", b"\x02"])
def test_cobs_decode_errors(bad):
    with pytest.raises(p.ProtocolError) as e:
        p.cobs_decode(bad)
    assert e.value.kind == "cobs"


# ------------------------------------------------------------------ decode_raw errors


def _raw(typ: int, payload: bytes, seq: int = 1) -> bytes:
    r = struct.pack("<BH", typ, seq) + payload
    return r + struct.pack("<H", p.crc16(r))


def _wire(raw: bytes) -> bytes:
    return p.cobs_encode(raw) + b"\x00"


@pytest.mark.parametrize("raw,kind", [
    (b"", "length"),
    (b"\x01\x02\x03\x04", "length"),
    (_raw(0x02, b"\x00" * 22)[:-1] + b"\x00", "crc"),
    (_raw(0x7F, b""), "type"),
    (_raw(0x02, b"\x00" * 21), "length"),  # valid CRC, wrong length
    (_raw(0x02, b"\x00" * 23), "length"),
    (_raw(0x10, b"\x00" * 4), "length"),
    (_raw(0x01, b"\x00" * 12), "length"),
    (_raw(0x03, b"\x00" * 18), "length"),
    (_raw(0x12, b"\x00"), "length"),
    (_raw(0x10, struct.pack("<3H", 0, 10001, 0)), "range"),
    (_raw(0x11, struct.pack("<H", 0)), "range"),
    (_raw(0x11, struct.pack("<H", 2001)), "range"),
])
def test_decode_raw_errors(raw, kind):
    with pytest.raises(p.ProtocolError) as e:
        p.decode_raw(raw, N)
    assert e.value.kind == kind


def test_encode_refuses_bad_messages():
    with pytest.raises(ValueError):
        p.encode_frame(p.Duty((0, 10001, 0)), 0)
    with pytest.raises(ValueError):
        p.encode_frame(p.Duty((-1, 0, 0)), 0)
    with pytest.raises(ValueError):
        p.encode_frame(p.Sensors(0, (1, 2, 3), (1, 2), (1, 2, 3)), 0)


@pytest.mark.parametrize("pct,wire", [(0.0, 0), (-5.0, 0), (float("nan"), 0), (float("-inf"), 0), (100.0, 10000),
                                      (150.0, 10000), (float("inf"), 10000), (50.0, 5000), (12.345, 1234),
                                      (0.004, 0), (0.006, 1)])
def test_duty_pct_to_wire(pct, wire):
    assert p.duty_pct_to_wire(pct) == wire


# ------------------------------------------------------------------ stream decoder


def test_stream_in_any_chunking():
    stream = b"".join(p.encode_frame(m, i) for i, m in enumerate(MESSAGES))
    for size in (1, 2, 3, 7, 64, len(stream)):
        dec = p.FrameDecoder(N)
        out = []
        for k in range(0, len(stream), size):
            out += dec.feed(stream[k:k + size])
        assert [m for _, m in out] == MESSAGES
        assert dec.counters.frames_bad == 0


def test_empty_frames_are_ignored():
    dec = p.FrameDecoder(N)
    assert dec.feed(b"\x00\x00\x00" + p.encode_frame(p.HelloReq(), 1) + b"\x00") == [(1, p.HelloReq())]
    assert dec.counters.frames_bad == 0


def test_valid_crc_wrong_length_is_counted_and_resyncs():
    dec = p.FrameDecoder(N)
    good = p.encode_frame(p.Duty((1, 2, 3)), 9)
    out = dec.feed(_wire(_raw(0x02, b"\x01" * 10)) + good)
    assert out == [(9, p.Duty((1, 2, 3)))]
    assert dec.counters.by_kind == {"length": 1} and dec.counters.frames_bad == 1


def test_overlong_run_without_delimiter():
    dec = p.FrameDecoder(N)
    good = p.encode_frame(p.Config(100), 3)
    out = dec.feed(b"\x55" * 50)
    out += dec.feed(b"\x55" * 500)  # keeps dropping without growing the buffer
    assert len(dec._buf) <= p.MAX_ENCODED_LEN
    out += dec.feed(b"\x00" + good)
    assert out == [(3, p.Config(100))]
    assert dec.counters.by_kind.get("overlong") == 1
    assert dec.counters.bytes_dropped >= 550


def test_overlong_frame_with_delimiter():
    dec = p.FrameDecoder(N)
    assert dec.feed(b"\x41" * 60 + b"\x42" * 10 + b"\x00" + p.encode_frame(p.HelloReq(), 2)) == [(2, p.HelloReq())]
    assert dec.counters.frames_bad == 1


VALID = [p.encode_frame(m, i) for i, m in enumerate(MESSAGES)]
frames_st = st.lists(st.sampled_from(range(len(MESSAGES))), min_size=1, max_size=12)


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=400), st.lists(st.integers(1, 64), max_size=20))
def test_random_bytes_never_raise(data, cuts):
    dec = p.FrameDecoder(N)
    k = 0
    for c in cuts + [len(data)]:
        dec.feed(data[k:k + c])
        k += c
    c_ = dec.counters
    assert c_.frames_good >= 0 and c_.frames_bad >= 0
    assert len(dec._buf) <= p.MAX_ENCODED_LEN


@settings(max_examples=300)
@given(st.binary(max_size=300), frames_st)
def test_valid_frames_after_garbage_are_decoded(garbage, idx):
    dec = p.FrameDecoder(N)
    dec.feed(garbage + b"\x00")
    out = dec.feed(b"".join(VALID[i] for i in idx))
    assert [m for _, m in out] == [MESSAGES[i] for i in idx]


@settings(max_examples=300)
@given(st.binary(max_size=300), frames_st)
def test_garbage_without_delimiter_costs_at_most_one_frame(garbage, idx):
    dec = p.FrameDecoder(N)
    out = dec.feed(garbage + b"".join(VALID[i] for i in idx))
    want = [MESSAGES[i] for i in idx]
    got = [m for _, m in out]
    assert got in (want, want[1:])


@settings(max_examples=300)
@given(frames_st, st.data())
def test_truncated_frames_resync(idx, data):
    stream = b""
    for i in idx:
        w = VALID[i]
        cut = data.draw(st.integers(0, len(w) - 1))  # a frame cut short (its delimiter lost too)
        stream += w[:cut] + b"\x00"  # the sender's next frame starts after a delimiter
    stream += VALID[0]
    dec = p.FrameDecoder(N)
    out = dec.feed(stream)
    assert [m for _, m in out][-1] == MESSAGES[0]
    assert all(m in MESSAGES for _, m in out)


@settings(max_examples=500)
@given(frames_st, st.data())
def test_bit_flips_lose_at_most_the_frames_they_touch(idx, data):
    stream = bytearray(b"".join(VALID[i] for i in idx))
    flips = data.draw(st.lists(st.integers(0, len(stream) * 8 - 1), min_size=1, max_size=3))
    for b in flips:
        stream[b // 8] ^= 1 << (b % 8)
    dec = p.FrameDecoder(N)
    out = dec.feed(bytes(stream) + b"\x00" + VALID[0])  # a clean frame after the damage
    assert out and out[-1][1] == MESSAGES[0]
    # each flip can damage the frame it is in and (by killing a delimiter) its neighbour
    assert len(out) - 1 >= len(idx) - 2 * len(flips)


@settings(max_examples=200)
@given(frames_st)
def test_valid_crc_wrong_length_streams(idx):
    """Frames with a correct CRC but the wrong payload length for their type never decode."""
    stream = b""
    for i in idx:
        raw = p.cobs_decode(VALID[i][:-1])
        stream += _wire(_raw(raw[0], raw[3:-2] + b"\x01"))  # one byte too long, CRC recomputed
    dec = p.FrameDecoder(N)
    assert dec.feed(stream + VALID[0]) == [(0, MESSAGES[0])]
    assert dec.counters.frames_bad == len(idx)


def _cobs_encode_bytewise(data: bytes) -> bytes:
    """COBS as first written (byte by byte): the reference the block-wise encoder must match."""
    out = bytearray(b"\x00")
    code_idx, code = 0, 1
    for b in data:
        if b == 0:
            out[code_idx] = code
            code_idx = len(out)
            out.append(0)
            code = 1
        else:
            out.append(b)
            code += 1
            if code == 0xFF:
                out[code_idx] = code
                code_idx = len(out)
                out.append(0)
                code = 1
    out[code_idx] = code
    return bytes(out)


def test_cobs_encode_gives_the_bytewise_encoders_bytes_and_round_trips():
    import random

    rng = random.Random(18)
    cases = [b"", b"\x00", b"\x00\x00", b"\x01" * 253, b"\x01" * 254, b"\x01" * 255, b"\x01" * 254 + b"\x00",
             b"\x00" + b"\x02" * 508 + b"\x00", bytes(range(256)) * 3]
    for _ in range(2000):
        n = rng.choice([rng.randint(0, 40), rng.randint(240, 800)])
        zeros = rng.choice([0.0, 0.01, 0.3])
        cases.append(bytes(0 if rng.random() < zeros else rng.randint(1, 255) for _ in range(n)))
    for data in cases:
        enc = p.cobs_encode(data)
        assert enc == _cobs_encode_bytewise(data), data[:20]
        assert 0 not in enc and p.cobs_decode(enc) == data
