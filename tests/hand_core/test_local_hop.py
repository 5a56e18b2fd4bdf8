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
