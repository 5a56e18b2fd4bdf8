"""CLI commands that talk to a running hand: `softhand status | cmd | grasp | release | echo | hz`.

Thin wrappers around `softhand.Hand` (the client API): they parse nothing, print the
result and turn it into an exit code (docs/cli.md has the table): 0 ok, 1 rejected or
failed (no router, no controller answered, a controller rejected the command, the
hand is not healthy for `status --check`), 2 usage or config error.
"""

from __future__ import annotations

import json
import sys
import threading
import time

from .contract import FINGERS, BoardStatus, ContractError, FingerCmd
from .hand import Hand, HandError, HandStatus, Verdict, message_type

ANSWER_TIMEOUT_S = 1.0


def _err(msg: str) -> None:
    print(f"softhand: {msg}", file=sys.stderr)


def _hand_cfg(args):
    from .cli import hand_config

    return hand_config(args)


def _connect(args, cfg, source: str = "cli") -> Hand | None:
    try:
        return Hand(args.endpoint, cfg.hand.id, zenoh_config=args.zenoh_config,
                    connect_timeout_s=2.0, source=source)
    except HandError as e:
        _err(str(e))
        return None


# ================================================================== status


def _fmt_counters(d: dict, limit: int = 8) -> str:
    items = [f"{k}={v}" for k, v in d.items() if v not in (0, "", None)]
    more = len(items) - limit
    return ", ".join(items[:limit]) + (f", +{more} more" if more > 0 else "")


def status(args) -> int:
    """Print the hand's health; `--json` always prints JSON, `--check` exits 1 unless the hand is whole."""
    cfg = _hand_cfg(args)
    try:
        hand = Hand(args.endpoint, cfg.hand.id, zenoh_config=args.zenoh_config,
                    connect_timeout_s=2.0)
    except HandError as e:
        if args.json:
            print(json.dumps({"endpoint": args.endpoint, "hand": cfg.hand.id, "error": str(e), "alive": [],
                              "board": None, "services": {}, "bad_messages": [], "link_up": False,
                              "missing": HandStatus([], None, {}, []).missing(cfg.hand.n_fingers), "ok": False},
                             indent=2, sort_keys=True))
        else:
            _err(str(e))
        return 1
    with hand:
        r = hand.status(args.timeout)
    missing = r.missing(cfg.hand.n_fingers)
    ok = not missing and r.link_up
    rc = 1 if args.check and not ok else 0
    if args.json:
        out = {"endpoint": args.endpoint, "hand": cfg.hand.id, **r.to_dict(), "missing": missing, "ok": ok}
        print(json.dumps(out, indent=2, sort_keys=True))
        return rc
    _print_status(args, cfg, r)
    if args.check:
        if ok:
            print("check: ok (board-io, force-estimator, every finger-controller alive; board link up)")
        else:
            why = ([f"not alive: {', '.join(missing)}"] if missing else []) + (
                [] if r.link_up else [f"board link {r.board.link if r.board else 'unknown (no board/status)'}"])
            _err(f"check failed: {'; '.join(why)}")
    return rc


def _print_status(args, cfg, r: HandStatus) -> None:
    print(f"hand {cfg.hand.id} on {args.endpoint}")
    names = sorted(set(r.alive) | set(r.services))
    if not names:
        print("  no service is alive")
    w = max([len(n) for n in names] + [7])
    print(f"  {'service':<{w}}  {'alive':<5}  {'state':<12}  counters")
    for n in names:
        s = r.services.get(n)
        print(f"  {n:<{w}}  {'yes' if n in r.alive else 'NO':<5}  {(s.state if s else '-'):<12}  "
              f"{_fmt_counters(s.counters) if s else ''}")
    board: BoardStatus | None = r.board
    if board is not None:
        b = board
        print(f"board: link {b.link} on {b.port}" + (f" ({b.board_kind} {b.firmware!r}, protocol v{b.protocol_version},"
                                                    f" {b.sensor_rate_hz} Hz)" if b.firmware or b.board_kind else ""))
        print(f"  frames good {b.frames_good}, bad {b.frames_bad}, bytes dropped {b.bytes_dropped}, seq gaps"
              f" {b.seq_gaps}, reconnects {b.reconnects}, stale vents {b.stale_vents}, bad bus msgs {b.bus_bad_msgs}")
        print(f"  duty % sent {', '.join(f'{d:.1f}' for d in b.duty_pct)}; board applies"
              f" {', '.join(f'{d:.1f}' for d in b.board_duty_pct)}; watchdog trips {b.board_watchdog_trips}"
              f"{' (VENTED by watchdog)' if b.board_watchdog_vented else ''}")
        if b.last_error:
            print(f"  last error: {b.last_error}")
        s = r.services.get("board-io")
        if s and "lat_sensor_to_write_p50_us" in s.info:
            print(f"  sensor frame -> duty write: p50 {s.info['lat_sensor_to_write_p50_us']} us,"
                  f" p99 {s.info.get('lat_sensor_to_write_p99_us')} us")
    elif "board-io" in r.alive:
        print("board: board-io is alive but published no board/status yet")
    for b in r.bad_messages[:5]:
        print(f"  bad message: {b}")


# ================================================================== commands


def _check_limits(cfg, i: int, c: FingerCmd) -> str:
    """The local hand file's limits, checked before anything is sent (the controller checks again)."""
    lim = cfg.limits
    if c.target_n is not None and c.target_n > lim.max_target_n:
        return f"finger {i}: target {c.target_n:g} N above the hand's limits.max_target_n {lim.max_target_n:g} N"
    if c.duty_pct is not None and c.duty_pct > lim.max_duty_pct:
        return f"finger {i}: duty {c.duty_pct:g} % above the hand's limits.max_duty_pct {lim.max_duty_pct:g} %"
    return ""


GRASP_LEASE_S = 1.0  # `softhand grasp` leases its commands and renews them while it runs (softhand.leases)
GRASP_RENEW_S = 0.25


def _what(c: FingerCmd) -> str:
    return f"{c.mode}" + (f" {c.target_n:g} N" if c.target_n is not None else "") + (
        f" {c.duty_pct:g} %" if c.duty_pct is not None else "")


def _send(args, cmds: dict[int, FingerCmd], hold_s: float | None = None) -> int:
    """Validate locally, send through Hand.commands, print each finger's own verdict.

    hold_s (leased commands): stay in the foreground renewing the lease for hold_s seconds (0: until
    Ctrl-C), then idle the fingers; if this process dies, the controllers vent when the lease runs out."""
    cfg = _hand_cfg(args)
    for i, c in cmds.items():
        try:
            c.validate()
        except ContractError as e:
            _err(f"finger {i}: invalid command: {e}")
            return 2
        reason = _check_limits(cfg, i, c)
        if reason:
            _err(f"rejected: {reason}")
            return 1
    hand = _connect(args, cfg)
    if hand is None:
        return 1
    with hand:
        verdicts: dict[int, Verdict] = hand.commands(cmds, timeout_s=ANSWER_TIMEOUT_S)
        rc = 0
        for i, v in verdicts.items():
            line = f"finger {i}: {_what(cmds[i])}: " + (f"accepted (mode {v.mode})" if v.accepted else v.reason)
            if v.accepted:
                print(line)
            else:
                _err(f"rejected: {line}" if v.mode else line)
                rc = 1
        if hold_s is not None and rc == 0:
            _hold(hand, cmds, hold_s)
    return rc


def _hold(hand: Hand, cmds: dict[int, FingerCmd], hold_s: float) -> None:
    """Renew the leased commands until hold_s (0: Ctrl-C / SIGTERM), then idle every finger."""
    import dataclasses
    import signal

    stop = {"now": False}

    def on_term(*_):
        stop["now"] = True

    old = signal.signal(signal.SIGTERM, on_term)
    print(f"holding (lease {GRASP_LEASE_S:g} s, renewed every {GRASP_RENEW_S:g} s); "
          + (f"releasing in {hold_s:g} s" if hold_s > 0 else "Ctrl-C releases"), flush=True)
    t_end = time.monotonic() + hold_s if hold_s > 0 else float("inf")
    try:
        while not stop["now"] and time.monotonic() < t_end:
            time.sleep(min(GRASP_RENEW_S, max(0.0, t_end - time.monotonic())))
            for i, c in cmds.items():
                hand.put_command(i, dataclasses.replace(c, issued_ns=time.time_ns()))
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, old)
        seq = max(c.seq or 0 for c in cmds.values()) + 1
        for i, c in cmds.items():
            hand.put_command(i, FingerCmd("idle", source=c.source, seq=seq, issued_ns=time.time_ns()))
        print("released: every finger idle", flush=True)


def cmd(args) -> int:
    mode, v = args.mode, args.value
    if mode in ("force", "approach", "duty") and v is None:
        _err(f"cmd {mode} needs a value ({'N' if mode != 'duty' else '%'})")
        return 2
    if mode in ("idle", "reset") and v is not None:
        _err(f"cmd {mode} takes no value")
        return 2
    c = FingerCmd(mode, target_n=v if mode in ("force", "approach") else None,
                  duty_pct=v if mode == "duty" else None, kp=args.kp, ki=args.ki, source="cli")
    return _send(args, {args.finger: c})


def grasp(args) -> int:
    if args.adaptive:
        return grasp_adaptive(args)
    f = args.force
    if f is None:
        _err("grasp needs --force N (or --adaptive)")
        return 2
    if args.no_lease:
        cmds = {i: FingerCmd(args.mode, target_n=(f if i == 3 else f / 2.0), source="cli grasp") for i in FINGERS}
        return _send(args, cmds)
    seq = time.time_ns() // 1000  # above any earlier `softhand grasp` (the controllers keep the last per source)
    cmds = {i: FingerCmd(args.mode, target_n=(f if i == 3 else f / 2.0), source="cli grasp", seq=seq,
                         issued_ns=time.time_ns(), lease_s=GRASP_LEASE_S) for i in FINGERS}
    return _send(args, cmds, hold_s=float(args.hold_s))


def grasp_adaptive(args) -> int:
    """`softhand grasp --adaptive`: softhand.policy on leased commands; slip reactions until --hold-s / Ctrl-C."""
    import dataclasses
    import signal

    from .policy import AdaptiveGrasp, PolicyParams, run_adaptive

    if args.force is not None:
        _err("grasp --adaptive finds the force itself: drop --force")
        return 2
    cfg = _hand_cfg(args)
    pol = AdaptiveGrasp(PolicyParams.installed(cfg))
    hand = _connect(args, cfg)
    if hand is None:
        return 1
    seq = [time.time_ns() // 1000]
    cmds: dict[int, FingerCmd] = {}

    def command(targets, mode):
        seq[0] += 1
        new = {i: FingerCmd(mode, target_n=f, source="cli grasp", seq=seq[0], issued_ns=time.time_ns(),
                            lease_s=GRASP_LEASE_S) for i, f in targets.items()}
        vs = hand.commands(new, timeout_s=ANSWER_TIMEOUT_S)
        for i, v in vs.items():
            if not v.accepted:
                raise HandError(f"finger {i}: {v.reason}")
        cmds.update(new)

    def renew():
        for i, c in cmds.items():
            hand.put_command(i, dataclasses.replace(c, issued_ns=time.time_ns()))

    stop = {"now": False}
    old = signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__("now", True))
    rc = 0
    last_renew = [time.monotonic()]

    def sleep(s):
        if time.monotonic() - last_renew[0] >= GRASP_RENEW_S:
            renew()
            last_renew[0] = time.monotonic()
        time.sleep(s)

    n_log = [0]

    def show(_d=None):
        for t, ph, ev in pol.log[n_log[0]:]:
            if ev:
                print(f"{ph}: {ev}", flush=True)
        n_log[0] = len(pol.log)

    hold_s = float(args.hold_s or 0.0)
    try:
        with hand:
            try:
                d = run_adaptive(pol, hand._observe, command, until=lambda d: (show(), d.ready or stop["now"])[1],
                                 sleep=sleep, timeout_s=2.0 * pol.params.phase_timeout_s + 2.0)
                if not d.ready:
                    _err(f"not ready (phase {pol.phase}): releasing")
                    rc = 1
                else:
                    print(f"ready to lift at {pol.force_n:.2f} N (limit {pol.limit_n:.2f} N); reacting to slip, "
                          + (f"releasing in {hold_s:g} s" if hold_s > 0 else "Ctrl-C releases"), flush=True)
                    t_end = time.monotonic() + hold_s if hold_s > 0 else float("inf")
                    while not stop["now"] and time.monotonic() < t_end:
                        obs = hand._observe()
                        if obs:
                            dd = pol.step(time.monotonic(), obs)
                            if dd.targets:
                                command(dd.targets, dd.mode)
                            show()
                        sleep(0.02)
            except KeyboardInterrupt:
                pass
            except HandError as e:
                _err(f"adaptive grasp: {e}")
                rc = 1
            finally:
                seq[0] += 1
                for i in FINGERS:
                    hand.put_command(i, FingerCmd("idle", source="cli grasp", seq=seq[0], issued_ns=time.time_ns()))
                print(f"released: every finger idle (final force {pol.force_n:.2f} N, {len(pol.raises)} raises)",
                      flush=True)
    finally:
        signal.signal(signal.SIGTERM, old)
    return rc


def release(args) -> int:
    return _send(args, {i: FingerCmd("idle", source="cli release") for i in FINGERS})


# ================================================================== echo, hz


def _decode_any(key: str, payload: bytes):
    """The contract message on `key` as a dict, or a generic msgpack decode, or a byte count."""
    cls = message_type(key)
    if cls is not None:
        try:
            return cls.decode(payload).to_dict()
        except ContractError as e:
            return {"_bad_message": str(e), "_bytes": len(payload)}
    try:
        from .contract import unpack

        return unpack(payload)
    except Exception:
        return {"_bytes": len(payload)}


def _key(cfg, topic: str) -> str:
    return topic if topic.startswith("softhand/") else f"softhand/{cfg.hand.id}/{topic.lstrip('/')}"


def echo(args) -> int:
    """Print each message on KEY, decoded (`--json`: one JSON object a line); `--count N` then exit."""
    cfg = _hand_cfg(args)
    hand = _connect(args, cfg)
    if hand is None:
        return 1
    done = threading.Event()
    lock = threading.Lock()
    n = [0]

    def on(sample):
        key = str(sample.key_expr)
        msg = _decode_any(key, sample.payload.to_bytes())
        with lock:
            if done.is_set():
                return
            n[0] += 1
            if args.json:
                line = json.dumps({"key": key, "t_rx_ns": time.time_ns(), "msg": msg}, sort_keys=True, default=str)
            else:
                line = f"{key}: " + ", ".join(f"{k}={v}" for k, v in msg.items())
            print(line, flush=True)
            if args.count and n[0] >= args.count:
                done.set()

    with hand:
        hand.subscribe(_key(cfg, args.key), on, raw=True)
        ok = done.wait(args.timeout) if args.timeout else done.wait() if args.count else _forever(done)
    if args.count and not ok:
        _err(f"{n[0]} of {args.count} messages on {_key(cfg, args.key)} within {args.timeout:g} s")
        return 1
    return 0


def _forever(ev: threading.Event) -> bool:
    while not ev.wait(0.5):
        pass
    return True


def hz(args) -> int:
    """Print the message rate on KEY (each matching key) every --window s; `--count N` reports then exit."""
    cfg = _hand_cfg(args)
    hand = _connect(args, cfg)
    if hand is None:
        return 1
    lock = threading.Lock()
    times: dict[str, list[float]] = {}

    def on(sample):
        t = time.monotonic()
        with lock:
            times.setdefault(str(sample.key_expr), []).append(t)

    reports = 0
    with hand:
        hand.subscribe(_key(cfg, args.key), on, raw=True)
        t0 = time.monotonic()
        while not args.count or reports < args.count:
            time.sleep(max(0.0, t0 + (reports + 1) * args.window - time.monotonic()))
            reports += 1
            with lock:
                snap = dict(times)
                times.clear()
            rows = _rates(snap, args.window)
            if args.json:
                print(json.dumps({"window_s": args.window, "rates": rows}, sort_keys=True), flush=True)
            elif not rows:
                print(f"no messages on {_key(cfg, args.key)} in {args.window:g} s", flush=True)
            for k, r in sorted(rows.items()) if not args.json else ():
                print(f"{k}: {r['rate_hz']:.1f} Hz (n {r['n']}, period min {r['period_min_ms']:.2f} ms, "
                      f"max {r['period_max_ms']:.2f} ms, std {r['period_std_ms']:.2f} ms)", flush=True)
    return 0


def _rates(times: dict[str, list[float]], window_s: float) -> dict[str, dict]:
    out = {}
    for k, ts in times.items():
        d = [b - a for a, b in zip(ts, ts[1:])]
        mean = sum(d) / len(d) if d else 0.0
        std = (sum((x - mean) ** 2 for x in d) / len(d)) ** 0.5 if d else 0.0
        out[k] = {"n": len(ts), "rate_hz": len(ts) / window_s, "period_min_ms": min(d) * 1e3 if d else 0.0,
                  "period_max_ms": max(d) * 1e3 if d else 0.0, "period_std_ms": std * 1e3}
    return out
