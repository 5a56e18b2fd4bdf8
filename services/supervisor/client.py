"""The Supervisor: the experiment side of the bus (commands out with leases, latest messages and captures in)."""

from __future__ import annotations

import dataclasses
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from softhand import contract as C
from softhand import paths
from softhand.bus import (
    StopFlag,
    TypedPublisher,
    default_endpoint,
    free_port,
    live_services,
    open_session,
    typed_publisher,
    typed_subscriber,
    wait_for_services,
)
from softhand.config import HandConfig
from softhand.experiment_config import ExperimentConfig
from softhand.hand import Hand, Verdict
from softhand.registry import HAND_SERVICES  # the services every experiment on a hand needs
from softhand.topics import TOPICS, Topic

from .capture import _KINDS, Capture
from .errors import Interrupted, MissingServices
from .results import say


class _Stop(StopFlag):
    """StopFlag whose second SIGINT raises KeyboardInterrupt at once (a stuck experiment)."""

    def _handler(self, signum, frame):
        again = self.event.is_set()
        super()._handler(signum, frame)
        if again and signum == signal.SIGINT:
            raise KeyboardInterrupt


LEASE_S = 1.0  # every active command the supervisor sends holds only while it renews it (softhand.leases)
RENEW_S = 0.25  # four renewals per lease: a supervisor stalled 0.75 s still holds; one killed vents in 1 s


class Supervisor:
    """The experiment side of the bus: commands out, latest messages and captures in.

    Active commands carry a lease, renewed every RENEW_S by a thread of this process: if the
    supervisor dies mid-grasp (SIGKILL included), every finger it drove vents within LEASE_S."""

    def __init__(self, args: ExperimentConfig, name: str, out: Path | str | None = None, log_path: Path | str | None = None,
                 connect_timeout_s: float = 5.0):
        from softhand.cli import hand_config

        self.args = args  # the experiment's typed config
        self.name = name
        self.source = f"supervisor:{name}"
        self.stop = _Stop(install=True)
        self.out = Path(out).resolve() if out else None
        self.duration_scale = float(args.duration_scale)
        self.rng = np.random.default_rng(args.seed)
        self.profile: str | None = args.gains
        self.stack = None
        self._stack_log = None
        self._lock = threading.Lock()
        self._latest: dict[tuple[str, int], object] = {}
        self._counts: dict[tuple[str, int], int] = {}
        self._captures: list[Capture] = []
        self._subs = []
        self._pubs: dict[tuple, TypedPublisher] = {}
        self._scene_counter = int(time.time() * 1000) % 1_000_000_000
        # command seq: above anything an earlier supervisor of this name sent (controllers keep the last)
        self._cmd_seq = time.time_ns() // 1000
        self._leased: dict[int, tuple[C.FingerCmd, int]] = {}  # finger -> (command, time.time_ns() sent)
        self._pub_lock = threading.Lock()
        self._renew_stop = threading.Event()
        self._renewer: threading.Thread | None = None
        self.session = None
        self.hand: Hand | None = None
        self.cfg: HandConfig = hand_config(args)
        self.sim_requested = bool(args.sim)
        self.sim_profile_seen: str | None = None
        self.sim_info: dict = {}  # the sim-board's latest status info
        try:
            if self.sim_requested:
                self._start_sim(log_path)
            else:
                self.endpoint = args.endpoint or default_endpoint()
            self.hand_id = self.cfg.hand.id
            self.keys = C.Keys(self.hand_id)
            try:
                self.session = open_session(self.endpoint, "client", args.zenoh_config,
                                            wait_s=connect_timeout_s)
            except ConnectionError as e:
                raise MissingServices(["router", *HAND_SERVICES], self.endpoint, self.hand_id,
                                      hint=f"no router answers ({e}); start the hand with `softhand up`"
                                           " or run with --sim") from None
            self.hand = Hand(session=self.session, hand_id=self.hand_id, source=self.source)
            self._subscribe()
            self.is_sim = "sim-board" in live_services(self.session, self.keys, 1.0)
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------ sim stack
    def _start_sim(self, log_path) -> None:
        from softhand.cli import service_args
        from softhand.launcher import Stack

        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        cal = self.args.calibration_dir
        if cal:
            cal_dir = Path(cal).resolve()
        else:
            base = self.out.parent if self.out else paths.results_dir().resolve()
            cal_dir = base / "sim-calibration"
        cal_dir.mkdir(parents=True, exist_ok=True)
        self.calibration_dir = cal_dir
        self.cfg.estimator.calibration_dir = str(cal_dir)
        if log_path is None:
            log_path = (self.out / "services.log") if self.out else Path(os.devnull)
        self._stack_log = open(log_path, "a", buffering=1)
        self.stack_log_path = Path(log_path)
        say(f"[{self.name}] starting a private simulated hand on {self.endpoint} "
            f"(calibration in {cal_dir}; service logs in {log_path})")
        self.stack = Stack(self.endpoint, hand_file=self.args.hand, hand_id=self.cfg.hand.id,
                           sim=True, calibration_dir=str(cal_dir), out=self._stack_log,
                           zenoh_config=self.args.zenoh_config, sim_profile=self.args.sim_profile,
                           board=self.args.board, extra_args=service_args(self.args))
        self.stack.start(timeout_s=40.0)

    # ------------------------------------------------------------ subscriptions
    def _subscribe(self) -> None:
        hand = self.keys.hand
        for kind, topic in _KINDS.items():
            for i in (C.FINGERS if topic.per_finger else (None,)):
                self._subs.append(typed_subscriber(self.session, topic, hand, self._cb(kind, i or 0), self._bad,
                                                   finger=i))
        self._subs.append(typed_subscriber(self.session, TOPICS.status, hand, self._on_sim_status, self._bad,
                                           service="sim-board"))

    def _on_sim_status(self, st: C.ServiceStatus) -> None:
        """The sim-board's own word on its plant (status info: sim_profile, finger<i>_length_mm, ... at 1 Hz)."""
        info = dict(st.info or {})
        self.sim_info = info
        prof = info.get("sim_profile")
        if isinstance(prof, str):
            self.sim_profile_seen = prof

    def sim_status(self, key: str, timeout_s: float = 2.5):
        """One value of the simulated hand's status info (None on a real hand, or when it does not report it)."""
        if not self.is_sim:
            return None
        self.wait_for(lambda: key in self.sim_info, timeout_s, interval_s=0.05)
        return self.sim_info.get(key)

    def sim_profile(self, timeout_s: float = 2.5) -> str | None:
        """The plant profile of the simulated hand (None on a real hand); waits for its status."""
        if not self.is_sim:
            return None
        deadline = time.monotonic() + timeout_s
        while self.sim_profile_seen is None and time.monotonic() < deadline:
            time.sleep(0.05)
        return self.sim_profile_seen or self.args.sim_profile

    def _bad(self, _key: str, _err: Exception) -> None:
        with self._lock:
            self._counts[("bad", 0)] = self._counts.get(("bad", 0), 0) + 1

    def _cb(self, kind: str, finger: int):
        def on_sample(msg):
            t = time.time_ns()
            with self._lock:
                self._latest[(kind, finger)] = msg
                self._counts[(kind, finger)] = self._counts.get((kind, finger), 0) + 1
                caps = list(self._captures)
            for c in caps:
                c._add(kind, finger, msg, t)
        return on_sample

    def _add_capture(self, cap: Capture) -> None:
        with self._lock:
            self._captures.append(cap)

    def _remove_capture(self, cap: Capture) -> None:
        with self._lock:
            if cap in self._captures:
                self._captures.remove(cap)

    def capture(self) -> Capture:
        return Capture(self)

    def state(self, i: int) -> C.FingerState | None:
        with self._lock:
            return self._latest.get(("state", i))

    def control(self, i: int) -> C.FingerControl | None:
        with self._lock:
            return self._latest.get(("control", i))

    def duty(self, i: int) -> C.FingerDuty | None:
        with self._lock:
            return self._latest.get(("duty", i))

    def truth(self) -> C.SimTruth | None:
        with self._lock:
            return self._latest.get(("truth", 0))

    def sensors(self) -> C.SensorFrame | None:
        with self._lock:
            return self._latest.get(("sensors", 0))

    def received(self, kind: str, finger: int = 0) -> int:
        """How many messages of `kind` arrived so far (finger 0 for truth/sensors)."""
        with self._lock:
            return self._counts.get((kind, finger), 0)

    def pressure_kpa(self, i: int) -> float | None:
        """Chamber pressure of finger i: the board's sensor when it has one, else the sim's truth."""
        s = self.sensors()
        if s is not None and s.pressure_kpa[i - 1] > 0.0:
            return float(s.pressure_kpa[i - 1])
        t = self.truth()
        if t is not None:
            return float(t.pressure_kpa[i - 1])
        return None if s is None else float(s.pressure_kpa[i - 1])

    # ------------------------------------------------------------ checks
    def require(self, names: Iterable[str], timeout_s: float = 3.0) -> None:
        names = list(names)
        missing = wait_for_services(self.session, self.keys, names, timeout_s)
        if missing:
            raise MissingServices(missing, self.endpoint, self.hand_id)

    def check(self) -> None:
        """Raise Interrupted when Ctrl-C was pressed."""
        if self.stop:
            raise Interrupted()

    # ------------------------------------------------------------ time
    def scaled(self, seconds: float, minimum: float = 0.0) -> float:
        """A hold of `seconds` shortened by --duration-scale (never below `minimum`)."""
        return max(seconds * self.duration_scale, minimum)

    def sleep(self, seconds: float) -> None:
        if self.stop.wait(max(seconds, 0.0)):
            raise Interrupted()

    def wait_for(self, pred: Callable[[], object], timeout_s: float, interval_s: float = 0.01) -> bool:
        """Poll `pred` until truthy (True) or the deadline (False); raises Interrupted on Ctrl-C."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                if pred():
                    return True
            except (TypeError, AttributeError):  # a message not received yet (None.field)
                pass
            if time.monotonic() >= deadline:
                return False
            if self.stop.wait(interval_s):
                raise Interrupted()

    def seed(self) -> int:
        """A fresh reproducible integer seed (for sim trials) from --seed."""
        return int(self.rng.integers(0, 2**31 - 1))

    # ------------------------------------------------------------ output
    def _pub(self, topic: Topic, finger: int | None = None) -> TypedPublisher:
        """Declared once per key; commands, scenes and actions block rather than drop (softhand.topics)."""
        key = (topic.name, finger)
        with self._pub_lock:  # the renewer thread publishes too
            p = self._pubs.get(key)
            if p is None:
                p = self._pubs[key] = typed_publisher(self.session, topic, self.keys.hand, finger)
            return p

    def gains(self, profile: str | None = None) -> tuple[float, float]:
        g = self.cfg.gains(profile or self.profile)
        return g.kp, g.ki

    def law(self, profile: str | None = None) -> str:
        """The eq. 5 reading (contract.Law value) of a gain profile."""
        return str(self.cfg.gains(profile or self.profile).law)

    def command(self, finger: int, mode: str, target_n: float | None = None, duty_pct: float | None = None,
                kp: float | None = None, ki: float | None = None, profile: str | None = None,
                law: str | None = None) -> C.FingerCmd:
        """Publish finger/<i>/cmd. For force/approach the gains and law of `profile` (or sup.profile,
        i.e. --gains) are sent unless kp/ki/law are given; with neither, the controller's own."""
        prof = profile or self.profile
        if mode in ("force", "approach") and prof and (kp is None or ki is None or law is None):
            gkp, gki = self.gains(prof)
            kp = gkp if kp is None else kp
            ki = gki if ki is None else ki
            law = self.law(prof) if law is None else law
        active = mode in ("duty", "approach", "force")
        with self._pub_lock:
            self._cmd_seq += 1
            seq = self._cmd_seq
        cmd = C.FingerCmd(mode=mode, target_n=None if target_n is None else float(target_n),
                          duty_pct=None if duty_pct is None else float(duty_pct),
                          kp=None if kp is None else float(kp), ki=None if ki is None else float(ki),
                          source=self.source, law=None if law is None else str(law),
                          seq=seq, issued_ns=time.time_ns(), lease_s=LEASE_S if active else None)
        cmd.validate()
        with self._pub_lock:
            if active:
                self._leased[finger] = (cmd, cmd.issued_ns)
            else:
                self._leased.pop(finger, None)
        self._pub(TOPICS.finger_cmd, finger).put(cmd)
        if active:
            self._start_renewer()
        return cmd

    def command_verdict(self, finger: int, mode: str, timeout_s: float = 1.0, **kw) -> Verdict:
        """Like `command`, but waits for the controller's verdict on this very command (softhand.Hand)."""
        kw = {k: v for k, v in kw.items() if v is not None}
        prof = kw.pop("profile", None) or self.profile
        if mode in ("force", "approach") and prof and ("kp" not in kw or "ki" not in kw):
            gkp, gki = self.gains(prof)
            kw.setdefault("kp", gkp)
            kw.setdefault("ki", gki)
        return self.hand.command(finger, mode, timeout_s=timeout_s, **kw)

    def hand_ran(self, timeout_s: float = 2.0) -> dict:
        """What the hand really runs, as its services report it (results.json `hand_ran`)."""
        st = self.hand.status(timeout_s)
        ctl = {n: {k: s.info.get(k) for k in ("control_hz", "drive", "transfer", "kp", "ki")}
               for n, s in sorted(st.services.items()) if n.startswith("finger-controller")}
        return {"board_sensor_rate_hz": st.board.sensor_rate_hz if st.board else None,
                "board": {"kind": st.board.board_kind, "firmware": st.board.firmware, "link": st.board.link}
                if st.board else None, "controllers": ctl, "alive": st.alive}

    def _start_renewer(self) -> None:
        if self._renewer is None or not self._renewer.is_alive():
            self._renewer = threading.Thread(target=self._renew_loop, name="lease-renewer", daemon=True)
            self._renewer.start()

    def _renew_loop(self) -> None:
        """Re-send each active command (same seq, fresh issued_ns) until it is replaced, idled, or the
        controller went idle by itself (then a renewal would be refused: stop sending it)."""
        while not self._renew_stop.wait(RENEW_S):
            if self.session is None:
                return
            with self._pub_lock:
                leased = dict(self._leased)
            for finger, (cmd, sent_ns) in leased.items():
                with self._lock:
                    ctl = self._latest.get(("control", finger))
                if (ctl is not None and ctl.mode == "idle" and ctl.t_ns > sent_ns
                        and time.time_ns() - sent_ns > int(0.5e9)):
                    with self._pub_lock:
                        if self._leased.get(finger, (None,))[0] is cmd:
                            del self._leased[finger]
                    continue
                try:
                    self._pub(TOPICS.finger_cmd, finger).put(dataclasses.replace(cmd, issued_ns=time.time_ns()))
                except Exception:
                    return  # the session is closing

    def vent_all(self) -> None:
        """Every finger to idle (duty 0): the safe state."""
        if self.session is None:
            return
        for _ in range(2):
            for i in C.FINGERS:
                try:
                    self.command(i, "idle")
                except Exception:
                    pass
            time.sleep(0.02)

    def _next_scene_id(self) -> int:
        self._scene_counter = (self._scene_counter + 1) % (2**31)
        return self._scene_counter

    def place(self, obj: str, distance_mm=None, trial_seed: int | None = None, timeout_s: float = 2.0,
              text: str | None = None) -> C.SimTruth | None:
        """Put `obj` in front of the hand. Sim: publish sim/scene and wait until sim/truth echoes
        its scene_id (TimeoutError otherwise). Real hand: ask the operator."""
        if distance_mm is not None and not isinstance(distance_mm, (list, tuple, np.ndarray)):
            distance_mm = [float(distance_mm)] * C.N_FINGERS
        if distance_mm is not None:
            distance_mm = [float(d) for d in distance_mm]
        if not self.is_sim:
            where = "" if distance_mm is None else " at " + "/".join(f"{d:g}" for d in distance_mm) + \
                " mm from fingers 1/2/3"
            self.prompt(text or ("Clear the hand of any object" if obj == "none"
                                 else f"Place the {obj}{where}") + ", then press Enter")
            return None
        sid = self._next_scene_id()
        scene = C.SimScene(object=obj, distance_mm=distance_mm, trial_seed=trial_seed, scene_id=sid)
        scene.validate()
        data = scene.encode()
        deadline = time.monotonic() + timeout_s
        while True:
            self._pub(TOPICS.sim_scene).put(data)
            if self.wait_for(lambda: self.truth().scene_id == sid, min(0.3, max(deadline - time.monotonic(), 0))):
                return self.truth()
            if time.monotonic() >= deadline:
                raise TimeoutError(f"the sim did not apply scene {obj!r} (scene_id {sid}) within {timeout_s} s")

    def action(self, name: str, text: str | None = None, **kw) -> None:
        """Move the (simulated) arm: lift-shake, lower, release-object. Real hand: ask the operator."""
        if not self.is_sim:
            human = {"lift-shake": "Lift the hand 30 cm and shake it", "lower": "Lower the hand",
                     "release-object": "Take the object out of the hand"}.get(name, name)
            self.prompt(text or f"{human}, then press Enter")
            return
        msg = C.SimAction(action=name, **kw)
        msg.validate()
        self._pub(TOPICS.sim_action).put(msg)

    def prompt(self, text: str) -> str:
        """Ask the operator (real hand). With --yes, or on the sim, print and go on."""
        if self.is_sim or self.args.yes:
            say(f"[{self.name}] {text} (skipped: {'sim' if self.is_sim else '--yes'})")
            return ""
        try:
            return input(f"[{self.name}] {text} ")
        except EOFError:
            return ""

    # ------------------------------------------------------------ lifetime
    def close(self) -> None:
        self._renew_stop.set()
        try:
            self.vent_all()
        except Exception:
            pass
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self._subs = []
        if self.hand is not None:
            self.hand.close()  # its subscribers; the session is the supervisor's
            self.hand = None
        if self.session is not None:
            try:
                self.session.close()
            except Exception:
                pass
            self.session = None
        if self.stack is not None:
            self.stack.stop()
            self.stack = None
        if self._stack_log is not None:
            try:
                self._stack_log.close()
            except Exception:
                pass
            self._stack_log = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ------------------------------------------------------------------ recorder
