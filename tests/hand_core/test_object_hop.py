"""The object hop (docs/decisions/0029, revision): a LocalHop subscriber gets the publisher's message, checked
by the wire decode's own checkers into a copy, and msgpack runs only for a bus copy someone outside reads."""

from __future__ import annotations

import enum
import math
import random
import threading
import time

import numpy as np
import pytest

from softhand import schema
from softhand.contract import ContractError, FingerDuty, FingerState, Message, Mode, SensorFrame
from softhand.pubsub import LocalHop, LocalSample, TypedPublisher, decoder
from softhand.topics import TOPICS

pytestmark = pytest.mark.timeout(60)

HOT = [(TOPICS.sensors, SensorFrame), (TOPICS.finger_state, FingerState), (TOPICS.finger_duty, FingerDuty)]


class _Small(enum.IntEnum):
    ONE = 1


class _Text(str):
    pass


def _valid(spec: schema.F, rng: random.Random):
    """A value its checker accepts, often at a bound."""
    k = spec.kind
    if k == "bool":
        return rng.random() < 0.5
    if k == "str":
        return rng.choice(spec.choices) if rng.random() < 0.5 else spec.enum(rng.choice(spec.choices))
    if k in ("ints", "floats"):
        el = schema.F("int" if k == "ints" else "float", spec.lo, spec.hi)
        return [_valid(el, rng) for _ in range(spec.length)]
    lo, hi = spec.lo, spec.hi
    r = rng.random()
    if k == "int":
        return lo if r < 0.2 else hi if r < 0.4 else rng.randint(lo, min(hi, lo + 10**6))
    return lo if r < 0.15 else hi if r < 0.3 else -0.0 if r < 0.35 and lo <= 0 <= hi else rng.uniform(lo, hi)


def _odd(spec: schema.F, v, rng: random.Random):
    """An edge or invalid variant of a valid value `v`: each the wire decode accepts or refuses in its own way."""
    k = spec.kind
    nums = [math.nan, math.inf, -math.inf, True, "1", None, 1.5]
    if k == "int":
        return rng.choice(nums + [spec.lo - 1, spec.hi + 1, float(v), _Small.ONE if spec.lo <= 1 <= spec.hi else v,
                                  np.float64(v)])
    if k == "float":
        return rng.choice(nums + [spec.lo - 1.0, spec.hi + 1e-9 * max(1.0, abs(spec.hi)), int(v), np.float64(v)])
    if k == "bool":
        return rng.choice([0, 1, None, "true"])
    if k == "str":
        return rng.choice(["nope", "", _Text(str(v)), None, 3, str(v).upper()])
    # a list: a tuple, a length off by one, one element odd, not a list at all
    i = rng.randrange(len(v))
    el = schema.F("int" if k == "ints" else "float", spec.lo, spec.hi)
    return rng.choice([tuple(v), v[:-1], v + v[:1], v[:i] + [_odd(el, v[i], rng)] + v[i + 1:], None, 5, {"a": 1}])


def _case(cls: type[Message], rng: random.Random) -> Message:
    vals = {n: _valid(s, rng) for n, s in cls.SPEC.items()}
    for n in rng.sample(list(vals), k=rng.choice([0, 0, 1, 1, 2])):
        vals[n] = _odd(cls.SPEC[n], vals[n], rng)
    return cls(**vals)


def _wire(dec, key, msg):
    """What a subscriber decodes of the bus bytes: the message, a ContractError, or None if msgpack cannot
    encode it (the publisher's put would raise; nothing to compare)."""
    try:
        data = msg.encode()
    except (TypeError, ValueError, OverflowError):
        return None
    try:
        return dec(LocalSample(key, data))
    except ContractError as e:
        return e


def _same_types(a, b) -> bool:
    if type(a) is not type(b):
        return False
    if isinstance(a, list):
        return len(a) == len(b) and all(type(x) is type(y) for x, y in zip(a, b))
    return True


@pytest.mark.parametrize(("topic", "cls"), HOT, ids=[c.__name__ for _, c in HOT])
def test_the_object_path_gives_what_the_wire_decode_gives_and_refuses_what_it_refuses(topic, cls):
    """Seeded random messages, a third of them with one or two odd fields (NaN, +-inf, a bound crossed, a
    bool or str for a number, a float for an int, a tuple, a wrong length, an IntEnum, a str subclass, a
    numpy float), and now and then a key naming another finger: the checked message equals
    decode(encode(msg)) with the same field types, or both raise ContractError."""
    rng = random.Random(18_0029 + len(cls.__name__))
    tally = {"equal": 0, "refused": 0, "unencodable": 0}
    for _ in range(3000):
        msg = _case(cls, rng)
        finger = None
        if topic.per_finger:
            f = getattr(msg, "finger", 1)
            finger = f if type(f) is int and f in (1, 2, 3) and rng.random() < 0.9 else rng.choice([1, 2, 3])
        dec = decoder(topic, finger if rng.random() < 0.5 else None)  # a key's finger given, or read off the key
        key = topic.key("hdiff", finger)
        want = _wire(dec, key, msg)
        if want is None:
            tally["unencodable"] += 1
            continue
        if isinstance(want, ContractError):
            with pytest.raises(ContractError):
                dec(LocalSample(key, msg))
            tally["refused"] += 1
            continue
        got = dec(LocalSample(key, msg))
        assert got == want and type(got) is cls
        for n in cls.SPEC:
            assert _same_types(getattr(got, n), getattr(want, n)), (n, getattr(got, n), getattr(want, n))
            if isinstance(getattr(got, n), list):
                assert getattr(got, n) is not getattr(msg, n), f"{n}: the publisher's list, not a copy"
        tally["equal"] += 1
    assert tally["equal"] > 1000 and tally["refused"] > 500, tally


def test_named_invalid_messages_are_refused_on_the_object_path_as_on_the_wire():
    st = FingerState(1, 7, 1, 10.0, 0.5, 0.1, 0.4, 0.4, True)
    bad = {
        "NaN force": FingerState(1, 7, 1, 10.0, math.nan, 0.1, 0.4, 0.4, True),
        "bend out of range": FingerState(1, 7, 1, 361.0, 0.5, 0.1, 0.4, 0.4, True),
        "finger 2 on finger 1's key": FingerState(2, 7, 1, 10.0, 0.5, 0.1, 0.4, 0.4, True),
        "negative seq": FingerState(1, -1, 1, 10.0, 0.5, 0.1, 0.4, 0.4, True),
    }
    key = TOPICS.finger_state.key("hbad", 1)
    dec = decoder(TOPICS.finger_state)
    assert dec(LocalSample(key, st)) == st
    for m in bad.values():
        for sample in (LocalSample(key, m.encode()), LocalSample(key, m)):
            with pytest.raises(ContractError):
                dec(sample)
    frame = SensorFrame(1, 2, 3, [1, 2], [1, 2, 3], [1, 2, 3], [0.0, 0.0, 0.0])  # two flex readings, not three
    for sample in (LocalSample(TOPICS.sensors.key("hbad"), frame.encode()), LocalSample("k", frame)):
        with pytest.raises(ContractError, match="expected 3 items"):
            decoder(TOPICS.sensors)(sample)
    duty = FingerDuty(3, 1, 1, 50.0, "sprint")
    with pytest.raises(ContractError, match="not one of"):
        decoder(TOPICS.finger_duty)(LocalSample(TOPICS.finger_duty.key("hbad", 3), duty))


def test_a_subscriber_shares_no_list_with_the_publisher_and_its_copy_is_its_own():
    """Two subscribers of one put each get their own instance; changing one touches neither the other, nor the
    publisher's message, nor the bytes of its bus copy."""
    flex = [100, 200, 300]
    frame = SensorFrame(5, 6, 7, flex, [1, 2, 3], (4, 5, 6), [1.0, 2.0, 3.0])
    sample = LocalSample(TOPICS.sensors.key("halias"), frame)
    dec = decoder(TOPICS.sensors)
    a, b = dec(sample), dec(sample)
    assert a == b and a is not b and a is not frame
    a.flex_adc[0] = 0
    a.pressure_kpa.append(9.0)
    assert frame.flex_adc == [100, 200, 300] and b.flex_adc == [100, 200, 300] and frame.pressure_kpa == [1.0, 2.0, 3.0]
    assert a.pressure_adc == [4, 5, 6] and type(a.pressure_adc) is list and frame.pressure_adc == (4, 5, 6)
    assert SensorFrame.decode(sample.payload.to_bytes()) == SensorFrame(5, 6, 7, flex, [1, 2, 3], [4, 5, 6],
                                                                         [1.0, 2.0, 3.0])


def _session(listen: str = "", connect: str = ""):
    import zenoh

    cfg = ('{mode:"peer", listen:{endpoints:[%s]}, connect:{endpoints:[%s]},'
           ' scouting:{multicast:{enabled:false}, gossip:{enabled:false}}}')
    return zenoh.open(zenoh.Config.from_json5(cfg % (listen, connect)))


class _Encodes:
    """Counts Message.encode calls per message type (the only way a message becomes msgpack bytes)."""

    def __init__(self, monkeypatch):
        self.n: dict[str, int] = {}
        real = Message.encode

        def counted(msg):
            self.n[type(msg).__name__] = self.n.get(type(msg).__name__, 0) + 1
            return real(msg)
        monkeypatch.setattr(Message, "encode", counted)


def test_no_encode_without_a_remote_subscriber_and_the_right_bytes_in_causal_order_with_one(monkeypatch):
    """A hand-core chain (sensor frame -> state -> duty, each a direct call) puts its messages as objects: with
    nobody outside the process subscribed, nothing is encoded; once a second session subscribes, it gets
    each message's bytes, once encoded, in put order, and the local subscribers get equal messages."""
    from softhand.testing import free_port

    hand = "hobj"
    hop = LocalHop([TOPICS.sensors.key(hand), TOPICS.finger_state.key(hand), TOPICS.finger_duty.key(hand)])
    port = free_port()
    a = _session(listen=f'"tcp/127.0.0.1:{port}"')
    b = _session(connect=f'"tcp/127.0.0.1:{port}"')
    enc = _Encodes(monkeypatch)
    local, remote, lock = [], [], threading.Lock()
    try:
        sensors = TypedPublisher(a, TOPICS.sensors, hand, local=hop)
        state = TypedPublisher(a, TOPICS.finger_state, hand, 1, local=hop)
        duty = TypedPublisher(a, TOPICS.finger_duty, hand, 1, local=hop)
        dec_frame, dec_state, dec_duty = (decoder(TOPICS.sensors), decoder(TOPICS.finger_state, 1),
                                          decoder(TOPICS.finger_duty))

        def estimator(sample):
            fr = dec_frame(sample)
            local.append(fr)
            state.put(FingerState(1, fr.seq, fr.t_ns, 10.0, 0.5, 0.1, 0.4, 0.4, True))

        def controller(sample):
            st = dec_state(sample)
            local.append(st)
            duty.put(FingerDuty(1, st.seq, st.t_ns, 12.5, Mode.FORCE, 9))

        hop.register(TOPICS.sensors.key(hand), estimator)
        hop.register(TOPICS.finger_state.key(hand, 1), controller)
        hop.register(TOPICS.finger_duty.key(hand), lambda s: local.append(dec_duty(s)))

        def frame(seq):
            return SensorFrame(seq, 1000 + seq, 3, [1, 2, 3], [4, 5, 6], [7, 8, 9], [0.5, 1.5, 2.5])

        sensors.put(frame(1))
        assert [type(m).__name__ for m in local] == ["SensorFrame", "FingerState", "FingerDuty"]
        assert enc.n == {} and sensors.skipped == state.skipped == duty.skipped == 1, "encoded for nobody"

        def on_bus(sample):
            with lock:
                remote.append((str(sample.key_expr), sample.payload.to_bytes()))

        sub = b.declare_subscriber(f"softhand/{hand}/**", on_bus)
        deadline = time.monotonic() + 10
        while not (sensors.remote and state.remote and duty.remote) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sensors.remote and state.remote and duty.remote, "the remote subscriber was never matched"
        local.clear()
        sensors.put(frame(2))
        while len(remote) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        want = [(sensors.key, local[0].encode()), (state.key, local[1].encode()), (duty.key, local[2].encode())]
        assert remote == want, "the bus copies: the right bytes, in causal order"
        assert local[0] == frame(2) and local[2] == FingerDuty(1, 2, 1002, 12.5, Mode.FORCE, 9)
        assert enc.n == {"SensorFrame": 2, "FingerState": 2, "FingerDuty": 2}, "once each (and once each above)"
        sub.undeclare()
        for p in (sensors, state, duty):
            p.undeclare()
    finally:
        b.close()
        a.close()


def test_a_raw_byte_reader_gets_the_bytes_encoded_once_and_a_bad_object_counts_as_bad_input(monkeypatch):
    """A subscriber that reads `payload.to_bytes()` gets the message's bytes, encoded on first ask and reused
    for the next reader; an invalid message put as an object reaches a Node's subscriber as a bad payload
    does (counted in `bad_msgs`, never passed to the callback)."""
    from softhand.bus import Node

    hand = "hraw"
    hop = LocalHop([TOPICS.finger_state.key(hand)])
    s = _session(listen='"tcp/127.0.0.1:0"')
    enc = _Encodes(monkeypatch)
    try:
        node = Node("force-estimator", hand, session=s, install_signals=False, local=hop)
        got, raw = [], []
        node.subscribe(TOPICS.finger_state, got.append, finger=1)
        hop.register(TOPICS.finger_state.key(hand, 1), lambda smp: raw.append(smp.payload.to_bytes()))
        hop.register(TOPICS.finger_state.key(hand, 1), lambda smp: raw.append(smp.payload.to_bytes()))
        pub = node.publisher(TOPICS.finger_state, finger=1)
        st = FingerState(1, 7, 1, 10.0, 0.5, 0.1, 0.4, 0.4, True)
        pub.put(st)
        assert got == [st] and got[0] is not st and raw == [st.encode()] * 2
        assert enc.n == {"FingerState": 2}, "once for both raw readers (and once here for the comparison)"
        pub.put(FingerState(1, 8, 1, 10.0, math.nan, 0.1, 0.4, 0.4, True))
        assert got == [st] and node.counters["bad_msgs"] == 1
        node.close()
        pub.undeclare()
    finally:
        s.close()
