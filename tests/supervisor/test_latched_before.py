"""A controller fault latched before a run (issue 15: latched until someone acts): an experiment refuses to
start and says what it is, or, with --reset-faults (what `experiment all` passes between its parts), resets it
and logs it in results.json `faults_reset`. The hand here is a stand-in for the Supervisor's two calls that
matter (the latest finger/<i>/control and a command); the path over the real bus is the experiments' own."""

from __future__ import annotations

import pytest

from softhand import contract as C
from softhand.experiment_config import ContactSwitchConfig
from softhand_services.supervisor import framework as FW
from softhand_services.supervisor.results import Results


class LatchedHand:
    def __init__(self, faults: dict[int, str]):
        self.faults = dict(faults)
        self.sent: list[tuple[int, str]] = []

    def control(self, i: int) -> C.FingerControl:
        return C.FingerControl(i, 1, 1, "idle", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False, False,
                               self.faults.get(i, ""), "")

    def command(self, i: int, mode: str) -> None:
        self.sent.append((i, mode))
        if mode == "reset":
            self.faults.pop(i, None)

    def wait_for(self, pred, timeout_s: float) -> bool:
        return bool(pred())


SAT = "saturated: force mode at the duty cap for 2.0 s without reaching the target"


def test_a_latched_fault_refuses_the_run_and_names_it(tmp_path):
    hand = LatchedHand({3: SAT})
    res = Results(tmp_path, "contact-switch", ContactSwitchConfig(out=str(tmp_path)))
    with pytest.raises(FW.LatchedFault, match=r"finger 3: saturated.*--reset-faults"):
        FW._latched_before(hand, ContactSwitchConfig(out=str(tmp_path)), res)
    assert hand.sent == [] and "faults_reset" not in res.metrics


def test_reset_faults_resets_only_the_latched_finger_and_logs_it(tmp_path):
    hand = LatchedHand({3: SAT})
    cfg = ContactSwitchConfig(out=str(tmp_path), reset_faults=True)
    res = Results(tmp_path, "contact-switch", cfg)
    FW._latched_before(hand, cfg, res)
    assert hand.sent == [(3, "reset")]
    assert res.metrics["faults_reset"] == {"3": SAT}


def test_no_fault_no_command(tmp_path):
    hand = LatchedHand({})
    cfg = ContactSwitchConfig(out=str(tmp_path), reset_faults=True)
    FW._latched_before(hand, cfg, Results(tmp_path, "contact-switch", cfg))
    assert hand.sent == []
