"""LocalHop (hand-core's in-process hop): which keys it keeps inside the process, and whom a put calls."""

from __future__ import annotations

from softhand.pubsub import LocalHop, LocalSample
from softhand.topics import TOPICS


def test_a_put_reaches_exactly_the_matching_subscribers_until_they_undeclare():
    hand = "h1"
    hop = LocalHop([TOPICS.sensors.key(hand), TOPICS.finger_state.key(hand), TOPICS.finger_duty.key(hand)])
    assert hop.wants(TOPICS.finger_state.key(hand, 2)) and hop.wants(TOPICS.sensors.key(hand))
    assert not hop.wants(TOPICS.finger_cmd.key(hand, 1)) and not hop.wants(TOPICS.finger_state.key("h2", 1))
    got = []

    def duty_any(s):
        got.append(("board-io", s.key_expr))

    def state_2(s):
        got.append(("ctl2", s.key_expr))

    hop.register(TOPICS.finger_duty.key(hand), duty_any)  # board-io: finger/*/duty
    hop.register(TOPICS.finger_state.key(hand, 2), state_2)
    v = hop.version
    assert hop.targets(TOPICS.finger_duty.key(hand, 3)) == (duty_any,)
    assert hop.targets(TOPICS.finger_state.key(hand, 2)) == (state_2,)
    assert hop.targets(TOPICS.finger_state.key(hand, 1)) == ()
    hop.unregister(state_2)
    assert hop.version > v and hop.targets(TOPICS.finger_state.key(hand, 2)) == ()
    s = LocalSample("k", b"\x01\x02", None)
    assert s.payload.to_bytes() == b"\x01\x02" and s.source_info is None


def _local_session():
    """A Zenoh session of its own (no router, nothing else on it): loopback only, no scouting, plain TCP."""
    import zenoh

    return zenoh.open(zenoh.Config.from_json5(
        '{mode:"peer", listen:{endpoints:["tcp/127.0.0.1:0"]}, connect:{endpoints:[]},'
        ' scouting:{multicast:{enabled:false}, gossip:{enabled:false}}}'))


def test_the_bus_copies_of_a_chain_go_out_after_it_in_put_order():
    """Valve first, telemetry after: puts made inside a direct-call chain reach Zenoh when the chain returns,
    in the order they were made (sensors, then the state it caused, then the control), and outside a chain at
    once. Without the deferral the bus saw the inner puts first (state, control, sensors)."""
    import threading
    import time

    from softhand.contract import FingerControl, FingerState
    from softhand.pubsub import TypedPublisher

    hand = "hdefer"
    hop = LocalHop([TOPICS.sensors.key(hand), TOPICS.finger_state.key(hand)])
    s = _local_session()
    seen, lock = [], threading.Lock()

    def on_bus(sample):
        with lock:
            seen.append(str(sample.key_expr).split("/", 2)[2])

    sub = s.declare_subscriber(f"softhand/{hand}/**", on_bus)
    try:
        sensors = TypedPublisher(s, TOPICS.sensors, hand).local_hop(hop)
        state = TypedPublisher(s, TOPICS.finger_state, hand, 1).local_hop(hop)
        control = TypedPublisher(s, TOPICS.finger_control, hand, 1).local_hop(hop)  # not a hot key
        st = FingerState(1, 7, 1, 10.0, 0.5, 0.1, 0.4, 0.4, True)
        ctl = FingerControl(1, 7, 1, "force", 1.0, 0.4, 0.6, 1.0, 2.0, 3.0, False, True)
        inside = []

        def estimator(sample):  # what the estimator does with a frame: a state, and it a control
            state.put(st)
            with lock:
                inside.append(list(seen))

        def controller(sample):
            control.put(ctl)

        hop.register(TOPICS.sensors.key(hand), estimator)
        hop.register(TOPICS.finger_state.key(hand, 1), controller)
        sensors.put(b"\x81\xa1v\x01")  # bytes: the bus copy is not decoded here
        deadline = time.monotonic() + 5
        while len(seen) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert seen == ["board/sensors", "finger/1/state", "finger/1/control"]
        assert inside == [[]], "nothing reached the bus while the chain ran"
        control.put(ctl)  # outside a chain: at once
        deadline = time.monotonic() + 5
        while len(seen) < 4 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert seen[3:] == ["finger/1/control"] and hop.chain.pending is None
    finally:
        sub.undeclare()
        s.close()


def test_a_hand_core_put_reaches_zenoh_only_while_a_subscriber_outside_the_process_matches():
    """hand-core's publishers leave a key nobody outside the process reads off the bus (no Zenoh put), and
    deliver again as soon as one subscribes: a real second session, linked over loopback."""
    import time

    import zenoh

    from softhand.contract import FingerControl
    from softhand.pubsub import TypedPublisher
    from softhand.testing import free_port

    hand = "hmatch"
    port = free_port()
    cfg = ('{mode:"peer", listen:{endpoints:[%s]}, connect:{endpoints:[%s]},'
           ' scouting:{multicast:{enabled:false}, gossip:{enabled:false}}}')
    a = zenoh.open(zenoh.Config.from_json5(cfg % (f'"tcp/127.0.0.1:{port}"', "")))
    b = zenoh.open(zenoh.Config.from_json5(cfg % ("", f'"tcp/127.0.0.1:{port}"')))
    got = []
    try:
        hop = LocalHop([TOPICS.finger_state.key(hand)])
        pub = TypedPublisher(a, TOPICS.finger_control, hand, 1, local=hop)
        same = a.declare_subscriber(TOPICS.finger_control.key(hand, 1), lambda s: got.append("same-session"))
        ctl = FingerControl(1, 7, 1, "force", 1.0, 0.4, 0.6, 1.0, 2.0, 3.0, False, True)
        pub.put(ctl)
        assert pub.skipped == 1 and not pub.remote, "no subscriber outside this process: no Zenoh put"
        sub = b.declare_subscriber(TOPICS.finger_control.key(hand, 1), lambda s: got.append(FingerControl.decode(
            s.payload.to_bytes()).seq))
        deadline = time.monotonic() + 10
        while not pub.remote and time.monotonic() < deadline:
            time.sleep(0.01)
        assert pub.remote, "the remote subscriber was never matched"
        pub.put(ctl)
        while not got and time.monotonic() < deadline:
            time.sleep(0.01)
        assert got == [7] and pub.skipped == 1
        sub.undeclare()
        while pub.remote and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not pub.remote
        same.undeclare()
        pub.undeclare()
    finally:
        b.close()
        a.close()
