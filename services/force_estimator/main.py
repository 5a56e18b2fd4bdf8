"""force-estimator: board/sensors -> finger/<i>/state, F_c = F_m - F_i(bend).

`softhand run force-estimator`. Every sensor frame is decoded once and turned
into one FingerState per finger (core.Estimator), published on finger/<i>/state
with the frame's seq and t_ns, on REAL_TIME express publishers declared once.
The work runs in the subscriber callback (no queue, no extra hop): about
tens of microseconds per frame, far below a 1 kHz period.

Models: config.calibration_path(i) (default <calibration_dir>/finger<i>.json),
loaded at start and polled every 0.5 s by the main thread; a new file that passes
the quality gates is used from the first frame at which that finger is open and
idle (never mid-grasp), a bad or rejected one is reported and the previous model kept.
`calibration/<i>` answers a query with CalibrationModel.encode() of the model
in use, or, when the finger has no model, with an error reply (reply.err)
whose payload is a UTF-8 text saying so.
"""

from __future__ import annotations

import logging
import time

import zenoh

from softhand import realtime
from softhand.bus import LatencyLog, Node, decoder
from softhand.contract import FINGERS
from softhand.estimator import Estimator
from softhand.force_models import Gates
from softhand.topics import TOPICS

from .models import ModelWatcher

log = logging.getLogger("force-estimator")

MODEL_POLL_S = 0.5
NO_MODEL_WARN_S = 60.0


class ForceEstimatorService:
    def __init__(self, cfg, node: Node, estimator: Estimator | None = None):
        self.cfg = cfg
        self.node = node
        self.est = estimator or Estimator(cfg)
        self.keys = node.keys
        self.paths = {i: cfg.calibration_path(i) for i in FINGERS}
        self.watcher = ModelWatcher(self.paths, self.est.set_model, Gates.from_config(cfg.estimator))
        self._no_model_warned: dict[int, float] = {}
        self._t_sum_ns = 0
        self._t_max_ns = 0
        self._t_n = 0
        self._cpu_sum_ns = 0
        self.gc_watch: realtime.GcWatch | None = None
        self.pubs = {}
        self.queryables = []
        self.sub = None
        self._decode = decoder(TOPICS.sensors)  # here, not in the Node: the latency log times the decode
        # raw stage timestamps for tools/bench_latency.py (env SOFTHAND_LATENCY_LOG; None = off)
        self.lat_log = LatencyLog.from_env(".estimator", ("seq", "t_ns", "t_recv_ns", "t_decoded_ns",
                                                           "t_computed_ns", "t_pub1_ns", "t_pub2_ns", "t_pub3_ns"))

    # --------------------------------------------------------------- hot path
    def on_frame(self, sample) -> None:
        t0 = time.perf_counter_ns()
        c0 = time.thread_time_ns()
        lg = self.lat_log
        if lg is not None:
            tw0 = time.time_ns()
        frame = self._decode(sample)  # ContractError -> node.bad_input
        pubs = self.pubs
        if lg is None:
            for st in self.est.step(frame):
                pubs[st.finger].put(st)
        else:
            tw1 = time.time_ns()
            states = self.est.step(frame)
            tw2 = time.time_ns()
            tp = []
            for st in states:
                pubs[st.finger].put(st)
                tp.append(time.time_ns())
            tp += [0] * (3 - len(tp))
            lg.add(frame.seq, frame.t_ns, tw0, tw1, tw2, *tp[:3])
        dt = time.perf_counter_ns() - t0
        self._cpu_sum_ns += time.thread_time_ns() - c0
        self._t_sum_ns += dt
        self._t_n += 1
        if dt > self._t_max_ns:
            self._t_max_ns = dt
        self.node.count("frames")

    # -------------------------------------------------------------- queryable
    def _queryable(self, finger: int):
        key = self.keys.calibration(finger)

        def handle(query):
            try:
                model = self.est.model(finger)
                if model is None:
                    query.reply_err(f"finger {finger} has no internal-force model "
                                    f"({self.paths[finger]}: {self.watcher.slots[finger].file_state}); F_i = 0")
                else:
                    query.reply(key, model.encode(), encoding=zenoh.Encoding(TOPICS.calibration.encoding))
                self.node.count("calibration_queries")
            except Exception:
                self.node.count("callback_errors")
                log.exception("calibration query on %s failed", key)

        return key, handle

    # ---------------------------------------------------------------- startup
    def start(self) -> None:
        self.watcher.poll()  # models before the first frame
        for i in FINGERS:
            self.pubs[i] = self.node.publisher(TOPICS.finger_state, finger=i)
        for i in FINGERS:
            key, handle = self._queryable(i)
            self.queryables.append(self.node.session.declare_queryable(key, handle))
        self.sub = self.node.subscribe(self.keys.sensors, self.on_frame)
        self.node.state = "running"
        self.node.info["filter"] = self.est.filter_description
        self.node.info["filter_delay_ms"] = round(self.est.filter_delay_s * 1e3, 3)
        self.node.info["calibration_dir"] = str(self.paths[FINGERS[0]].parent)[:1024]
        self.update_status_info()
        log.info("estimating contact force for fingers %s; filter %s; models from %s",
                 ",".join(map(str, FINGERS)), self.est.filter_description, self.paths[FINGERS[0]].parent)

    # -------------------------------------------------------------- slow path
    def update_status_info(self) -> None:
        node = self.node
        for i, slot in self.watcher.slots.items():
            m = self.est.model(i)
            node.info[f"finger{i}_model"] = "none" if m is None else f"degree {m.degree}"
            node.info[f"finger{i}_model_family"] = "none" if m is None else m.family_name
            pend = self.est.channels[i].pending_model
            node.info[f"finger{i}_model_pending"] = "" if pend is None else \
                f"{pend.family_name} degree {pend.degree}: waits for the finger to be open and idle"
            node.info[f"finger{i}_model_file"] = f"{slot.file_state}: {slot.path}"[:1024]
            node.info[f"finger{i}_model_error"] = slot.error[:1024]
            node.info[f"finger{i}_model_r2"] = float(m.r2) if m is not None else -1.0
            node.counters[f"finger{i}_model_degree"] = -1 if m is None else m.degree
        node.counters["model_loads"] = sum(s.loads for s in self.watcher.slots.values())
        node.counters["model_errors"] = sum(s.errors for s in self.watcher.slots.values())
        node.counters["model_rejected"] = sum(s.rejected for s in self.watcher.slots.values())
        node.counters["model_swaps"] = sum(ch.swaps for ch in self.est.channels.values())
        node.counters["irregular_dt"] = self.est.clock.irregular
        if self.gc_watch is not None:
            node.info.update(self.gc_watch.info())
        n = self._t_n
        if n:
            node.info["step_us_avg"] = round(self._t_sum_ns / n / 1e3, 2)
            node.info["step_us_max"] = round(self._t_max_ns / 1e3, 2)
            node.info["step_cpu_us_avg"] = round(self._cpu_sum_ns / n / 1e3, 2)
            self._t_sum_ns = self._t_max_ns = self._t_n = self._cpu_sum_ns = 0

    def warn_missing_models(self, now: float) -> None:
        for i in FINGERS:
            if self.est.model(i) is not None:
                self._no_model_warned.pop(i, None)
                continue
            last = self._no_model_warned.get(i)
            if last is None or now - last >= NO_MODEL_WARN_S:
                self._no_model_warned[i] = now
                log.warning("finger %d has NO internal-force model (%s): running with F_i = 0, so the contact "
                            "force is the raw FSR force; run `softhand calibrate`", i, self.paths[i])

    def run(self) -> int:
        self.start()
        self.gc_watch = realtime.after_startup(self.cfg.realtime)
        next_poll = time.monotonic() + MODEL_POLL_S
        period = min(0.1, 1.0 / max(self.cfg.rates.status_hz, 0.1))
        while True:
            now = time.monotonic()
            if now >= next_poll:
                next_poll = now + MODEL_POLL_S
                self.watcher.poll()
            self.warn_missing_models(now)
            if self.node.status_due(now):
                self.update_status_info()
                self.node.publish_status()
            if self.node.stop.wait(period):
                break
        return 0

    def close(self) -> None:
        if self.lat_log is not None:
            self.lat_log.close()
        for obj in [self.sub, *self.queryables]:
            try:
                if obj is not None:
                    obj.undeclare()
            except Exception:
                pass


def main(args) -> int:
    from softhand.cli import hand_config

    cfg = hand_config(args)
    est = Estimator(cfg)  # builds the ADC tables before touching the bus
    rt = realtime.apply_scheduling(cfg.realtime)  # before the session: Zenoh's threads inherit it
    node = Node("force-estimator", cfg.hand.id, args.endpoint, args.zenoh_config,
                status_hz=cfg.rates.status_hz)
    node.info.update(rt)
    svc = ForceEstimatorService(cfg, node, est)
    try:
        return svc.run()
    finally:
        svc.close()
        node.close()
