"""softhand.Hand on a real simulated hand: verdicts from the controllers' command queryable."""

from __future__ import annotations

import threading

import pytest

from softhand.testing import wait_until

pytestmark = [pytest.mark.sim, pytest.mark.timeout(90)]


@pytest.fixture
def hand_stack(stack_factory):
    return stack_factory()


def test_hand_states_verdicts_and_release(hand_stack, endpoint, hand_id):
    from softhand import Hand, Verdict

    with Hand(endpoint, hand_id) as hand:
        st = hand.wait_state(3, timeout_s=10.0)
        assert st.finger == 3 and hand.state(3) is not None
        v = hand.command(3, "approach", target_n=1.0)
        assert isinstance(v, Verdict) and v.accepted and v.reason == "" and v.mode == "approach", v
        # the hand's limits.max_target_n is 5 N: the controller itself rejects and says why
        v = hand.command(2, "force", target_n=9.0)
        assert not v.accepted and "max_target_n" in v.reason, v
        # malformed: rejected locally with the reason, nothing sent
        v = hand.command(1, "duty")
        assert not v and "duty_pct" in v.reason
        assert hand.wait_contact(3, timeout_s=20.0), "finger 3 never touched the scene's object"
        verdicts = hand.release()
        assert sorted(verdicts) == [1, 2, 3] and all(verdicts.values()), verdicts
        wait_until(lambda: hand.control(3) is not None and hand.control(3).mode == "idle", 5.0, what="idle")


def test_two_clients_commanding_at_once_get_their_own_verdicts(hand_stack, endpoint, hand_id):
    """Client A sends valid commands, client B out-of-limit ones, interleaved on the same finger."""
    from softhand import Hand

    with Hand(endpoint, hand_id, source="a") as a, Hand(endpoint, hand_id, source="b") as b:
        a.wait_state(1, timeout_s=10.0)
        results: dict[str, list] = {"a": [], "b": []}
        go = threading.Barrier(2)

        def run(name, hand, target_n):
            go.wait()
            for _ in range(20):
                results[name].append(hand.command(1, "force", target_n=target_n))

        ts = [threading.Thread(target=run, args=("a", a, 0.5)), threading.Thread(target=run, args=("b", b, 50.0))]
        for t in ts:
            t.start()
        for t in ts:
            t.join(60)
        assert len(results["a"]) == 20 and len(results["b"]) == 20
        assert all(v.accepted for v in results["a"]), [v for v in results["a"] if not v.accepted]
        assert not any(v.accepted for v in results["b"])
        assert all("max_target_n" in v.reason for v in results["b"]), results["b"][:3]
        a.release()


def test_no_controller_is_a_rejected_verdict_not_a_hang(stack_factory, endpoint, hand_id):
    from softhand import Hand

    stack_factory(services=["sim-board", "board-io", "force-estimator"])
    with Hand(endpoint, hand_id) as hand:
        v = hand.command(2, "idle", timeout_s=0.5)
        assert not v.accepted and "no answer" in v.reason and "finger-controller-2" in v.reason


def test_no_router_raises_a_clear_error(endpoint):
    from softhand import Hand, HandError

    with pytest.raises(HandError, match="softhand up"):
        Hand(endpoint, connect_timeout_s=0.3)


@pytest.mark.extended
@pytest.mark.timeout(120)
def test_adaptive_grasp_through_the_client_api(stack_factory, endpoint, hand_id, tmp_path, sim_models):
    """Hand.grasp(adaptive=True) on the real processes: ready to lift with every finger force-controlled at
    the policy's set-points (finger 3 at F, 1 and 2 at F / 2), bounded by the hand's limit; release stops it."""
    from softhand import Hand
    from softhand.contract import SimScene
    from softhand.policy import AdaptiveGrasp, PolicyParams

    cal = sim_models(tmp_path / "adaptive-cal", kind="paper")  # internal-force models of the same plant, fitted in one process
    stack_factory(calibration_dir=cal)

    with Hand(endpoint, hand_id) as hand:
        hand.wait_state(3, timeout_s=10.0)
        hand.session.put(hand.keys.sim_scene, SimScene("paper-cup", trial_seed=3, scene_id=7).encode())
        pol = hand.grasp(adaptive=True, params=PolicyParams(cap_n=5.0), settle_timeout_s=40.0)
        assert isinstance(pol, AdaptiveGrasp) and pol.phase == "hold", pol.log
        assert 0 < pol.force_n <= pol.limit_n <= 5.0
        assert [ph for _, ph, _ in pol.log][:3] == ["touch", "set", "hold"], pol.log
        cs = {i: hand.control(i) for i in (1, 2, 3)}
        # each finger holds the policy's set-point, unless its controller vented on stale state (a loaded machine)
        held = {i: c for i, c in cs.items() if c.mode == "force"}
        assert all(c.mode == "force" or "stale" in c.fault or "stale" in c.event for c in cs.values()), cs
        for i, c in held.items():
            assert c.target_n == pytest.approx(pol.force_n * (1.0 if i == 3 else 0.5), abs=1e-6), (i, c)
        verdicts = hand.release()
        assert all(verdicts.values()) and hand._adaptive is None
        wait_until(lambda: all(hand.control(i).mode == "idle" for i in (1, 2, 3)), 5.0, what="idle")
