"""Three hosts in network namespaces (board, compute, operator) plus an outsider, on the secure bus.

One hand across three `softhand up` stacks, each with its own router configured from
deploy/zenoh/multihost/*.json5 (addresses replaced by the namespaces' own), services as
clients of their host's router. A probe on the board host watches the simulator's truth
(the valves as they really are) and the controllers' status.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from netns import Lines, Net, available, now_ns

from softhand.testing import wait_until

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
EXAMPLE = {"b": "192.168.50.10", "c": "192.168.50.11", "o": "192.168.50.12"}
LOCAL = "tcp/127.0.0.1:7447"  # each namespace has its own loopback
ENV = {"SOFTHAND_BUS_MODE": "client", "SOFTHAND_NICE": "off"}

why_not = available()
pytestmark = [pytest.mark.multihost, pytest.mark.timeout(240),
              pytest.mark.skipif(why_not is not None, reason=why_not or "")]


def router_config(net: Net, host: str, tmp: Path) -> str:
    text = (REPO / "deploy/zenoh/multihost" / {"b": "board", "c": "compute", "o": "operator"}[host]
            ).with_suffix("").as_posix() + "-router.json5"
    body = Path(text).read_text()
    for h, a in EXAMPLE.items():
        body = body.replace(a, net.addr[h])
    out = tmp / f"router-{host}.json5"
    out.write_text(body)
    return str(out)


class Probe:
    def __init__(self, net: Net, hand_id: str):
        p = net.popen("b", [sys.executable, str(HERE / "probe.py"), "--endpoint", LOCAL, "--hand-id", hand_id,
                            "--seconds", "600"], env=ENV, stdout=subprocess.PIPE)
        self.out = Lines(p)
        wait_until(lambda: any('"ready"' in x for x in self.out.snapshot()), 20, what="probe ready")

    def events(self, since_ns: int = 0) -> list[dict]:
        ev = []
        for line in self.out.snapshot():
            try:
                d = json.loads(line)
            except ValueError:
                continue
            if d["t"] >= since_ns:
                ev.append(d)
        return ev

    def truths(self, since_ns: int = 0):
        return [(d["t"], d["duty"]) for d in self.events(since_ns) if "duty" in d]

    def cmds(self) -> dict[str, int]:
        c = {}
        for d in self.events():
            if d.get("svc", "").startswith("finger-controller-"):
                c[d["svc"]] = d["cmds"]
        return c

    def board_info(self) -> dict:
        info = {}
        for d in self.events():
            if d.get("svc") == "board-io":
                info = d["info"]
        return info


@pytest.fixture
def hosts(tmp_path):
    hand_id = "m" + uuid.uuid4().hex[:8]
    with Net(["b", "c", "o", "x"]) as net:
        common = ["--endpoint", LOCAL, "--hand-id", hand_id]
        logs = {}
        for h, services, extra in (("b", "sim-board,board-io", ["--sim"]),
                                   ("c", "force-estimator,finger-controller",
                                    ["--calibration-dir", str(tmp_path / "cal")]),
                                   ("o", "router", [])):
            p = net.popen(h, [sys.executable, "-m", "softhand", "up", "--services", services,
                              "--router-config", router_config(net, h, tmp_path), *common, *extra],
                          env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
            logs[h] = Lines(p)
        probe = Probe(net, hand_id)
        wait_until(lambda: len(probe.cmds()) == 3 and probe.board_info().get("link") == "up", 60,
                   what="controllers on the compute host and board-io on the board host report")
        try:
            yield net, hand_id, probe, logs
        except BaseException:
            raise
        finally:
            for h, lines in logs.items():  # shown when the test fails (pytest prints captured output)
                print(f"----- host {h}, last lines:\n" + "\n".join(lines.snapshot()[-25:]))


def cmd(net: Net, hand_id: str, *args: str, host: str = "o", timeout_s: float = 15.0):
    """A softhand command from a host; retried while a controller refuses it for a stale state (a
    loaded machine at start-up, or just after a partition), which is the controller doing its job."""
    deadline = time.monotonic() + timeout_s
    while True:
        r = net.softhand(host, *args, "--endpoint", LOCAL, "--hand-id", hand_id, env=ENV)
        if r.returncode == 0:
            return r.stdout
        if "stale-state" not in r.stderr or time.monotonic() > deadline:
            raise AssertionError(r.stdout + r.stderr)
        time.sleep(0.3)


def inflate(net: Net, hand_id: str, probe: Probe, fingers=(1, 2, 3), timeout_s: float = 30.0) -> None:
    """Command `duty 30` on these fingers from the operator host until the board applies it.

    board-io holds a finger it vented (a stale duty: a loaded machine at start-up, a partition)
    until its controller sends 0, so an operator releases (idle, duty 0) and commands again."""
    deadline = time.monotonic() + timeout_s
    while True:
        t = now_ns()
        try:  # a command may also find no answer while a router restarts
            cmd(net, hand_id, "release", timeout_s=3)
            for i in fingers:
                cmd(net, hand_id, "cmd", str(i), "duty", "30", timeout_s=3)
            wait_until(lambda: inflated(probe, t, fingers=[i - 1 for i in fingers]), 3, what="inflated")
            return
        except (AssertionError, subprocess.TimeoutExpired) as e:
            if time.monotonic() > deadline:
                raise AssertionError(f"fingers {fingers} never reached 30 % (last truth {probe.truths(t)[-1:]}): {e}") from e


def inflated(probe: Probe, since: int, fingers=(0, 1, 2), min_pct: float = 20.0) -> bool:
    t = probe.truths(since)
    return bool(t) and all(t[-1][1][i] >= min_pct for i in fingers)


def test_three_hosts_command_partition_outsider(hosts, tmp_path):
    net, hand_id, probe, logs = hosts

    # 1. the operator host commands the compute host's controllers; the board host's valves open
    inflate(net, hand_id, probe)
    time.sleep(2.0)  # a couple of board-io status periods for the cross-host latency
    info = probe.board_info()
    p50, p99 = info.get("lat_sensor_to_write_p50_us"), info.get("lat_sensor_to_write_p99_us")
    print(f"[multihost] sensor (board host) -> estimator+controller (compute host) -> valve write: "
          f"p50 {p50} us, p99 {p99} us")
    assert p50 and p50 > 0

    # 2. partition board host <-> the others: every finger vents within 250 ms, counted from the cut
    t_cut = now_ns()
    net.cut("c")
    net.cut("o")
    wait_until(lambda: any(all(d == 0 for d in duty) for t, duty in probe.truths(t_cut)), 5,
               what="every finger vented after the partition")
    t_vent = next(t for t, duty in probe.truths(t_cut) if all(d == 0 for d in duty))
    vent_ms = (t_vent - t_cut) / 1e6
    print(f"[multihost] partition -> all fingers vented in {vent_ms:.0f} ms")
    assert vent_ms <= 250, f"vented {vent_ms:.0f} ms after the partition"

    # 3. the link returns: nothing re-inflates until commanded again
    time.sleep(1.0)
    net.mend("c")
    net.mend("o")
    t_mend = now_ns()
    wait_until(lambda: all(probe.cmds().get(f"finger-controller-{i}") is not None for i in (1, 2, 3))
               and any(d.get("svc") == "finger-controller-1" for d in probe.events(t_mend + int(1.5e9))), 20,
               what="the compute host's status reaches the board host again")
    late = [duty for t, duty in probe.truths(t_cut + int(0.3e9))]
    assert late and max(max(d) for d in late) == 0.0, "a finger re-inflated without a new command"

    # 4. an outsider on a fourth host: no credentials, then a stolen viewer config; nothing moves
    before = probe.cmds()
    t_att = now_ns()
    board = f"{net.addr['b']}:7447"
    r = net.run("x", [sys.executable, str(HERE / "attacker.py"), "--plain", f"tcp/{board}", "--hand-id", hand_id])
    assert "refused" in r.stdout, r.stdout + r.stderr
    viewer = tmp_path / "viewer.json5"
    r = net.softhand("o", "bus-config", "--role", "viewer", "--out", str(viewer), "--endpoint", f"tls/{board}")
    assert r.returncode == 0, r.stderr
    r = net.run("x", [sys.executable, str(HERE / "attacker.py"), "--config", str(viewer), "--hand-id", hand_id])
    assert "connected" in r.stdout, r.stdout + r.stderr  # it may read ...
    wait_until(lambda: any(d.get("svc") == "finger-controller-1" for d in probe.events(now_ns() - int(0.2e9))), 5,
               interval_s=0.2, what="fresh controller status")
    time.sleep(1.2)
    assert probe.cmds() == before, f"cmds_accepted moved: {before} -> {probe.cmds()}"
    assert max(max(d) for t, d in probe.truths(t_att)) == 0.0, "... but it moved a valve"

    # 5. commanded again from the operator host: the fingers inflate (the watch sees a real change)
    inflate(net, hand_id, probe, fingers=(3,))
    cmd(net, hand_id, "release")


def router_pid(net: Net, host: str) -> int:
    """The pid of the router that host's `softhand up` started (its child, in the host's namespace)."""
    up = next(p for p in net.procs if p.args[3] == net.ns[host] or net.ns[host] in p.args)
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmdline = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == up.pid and b"run" in cmdline and b"router" in cmdline:
            return int(d.name)
    raise AssertionError(f"no router child of {up.pid} on host {host}")


@pytest.mark.slow  # ~50 s more; `pytest -m multihost` runs both tests (about 1.5 min)
def test_lossy_links_and_router_restarts(hosts):
    import os
    import signal

    net, hand_id, probe, logs = hosts
    inflate(net, hand_id, probe)

    # 1. 30 % loss and 50 ms delay (netem; loss only where the kernel has no netem) both ways for 4 s
    applied = [net.impair("c", 30, 50), net.impair("b", 30, 50)]
    print(f"[multihost] impairment: {applied[0]}")
    t_lossy = now_ns()
    time.sleep(4.0)
    lossy = probe.truths(t_lossy)
    assert lossy, "no truth under loss"
    # ... and when the commands stop coming (the compute host drops off) under that loss, it vents in time
    t_cut = now_ns()
    net.cut("c")
    wait_until(lambda: any(all(d == 0 for d in duty) for t, duty in probe.truths(t_cut)), 5,
               what="vented after the compute host dropped off a lossy link")
    t_vent = next(t for t, duty in probe.truths(t_cut) if all(d == 0 for d in duty))
    vent_ms = (t_vent - t_cut) / 1e6
    inflated_share = sum(1 for t, d in lossy if max(d) > 0) / len(lossy)
    print(f"[multihost] 30 % loss + 50 ms delay: fingers inflated in {inflated_share:.0%} of truth samples; "
          f"compute host gone -> vented in {vent_ms:.0f} ms")
    assert vent_ms <= 250
    net.mend("c")
    net.clear_impair("c")
    net.clear_impair("b")
    time.sleep(2.0)
    assert max(max(d) for t, d in probe.truths(t_cut + int(0.3e9))) == 0.0, "re-inflated without a command"

    # 2. a router restart on either host is survived: commands work again afterwards
    for host in ("b", "c"):
        pid = router_pid(net, host)
        t_kill = now_ns()
        os.kill(pid, signal.SIGKILL)
        wait_until(lambda: router_pid_or_none(net, host) not in (None, pid), 20, interval_s=0.2,
                   what=f"the {host} host's launcher restarted its router")

        try:
            inflate(net, hand_id, probe, fingers=(3,), timeout_s=40)  # commands flow again
        except AssertionError as e:
            # Zenoh's router mesh can come back carrying data but not the operator's queries (CI 2026-12-16: the
            # compute host's controllers had fresh state, the operator's commands found none for 40 s; upstream
            # eclipse-zenoh/zenoh#1886, #2767). The operator's remedy is to restart its own router: after that
            # the commands must flow
            print(f"[multihost] after the {host} router's restart the operator's commands found no controller: {e}")
            _restart_router(net, "o")
            inflate(net, hand_id, probe, fingers=(3,), timeout_s=40)
        print(f"[multihost] {host} router SIGKILLed: commands flow again after {(now_ns() - t_kill) / 1e9:.1f} s")
        cmd(net, hand_id, "release")
        wait_until(lambda: probe.truths(now_ns() - int(0.2e9)) and
                   max(probe.truths(now_ns() - int(0.2e9))[-1][1]) == 0, 10, what="released")


def _restart_router(net: Net, host: str) -> None:
    """SIGKILL that host's router and wait until its launcher has started a new one."""
    import os
    import signal

    pid = router_pid(net, host)
    os.kill(pid, signal.SIGKILL)
    wait_until(lambda: router_pid_or_none(net, host) not in (None, pid), 20, interval_s=0.2,
               what=f"the {host} host's launcher restarted its router")


def router_pid_or_none(net: Net, host: str):
    try:
        return router_pid(net, host)
    except AssertionError:
        return None
