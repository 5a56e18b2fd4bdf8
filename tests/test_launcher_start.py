"""The launcher's router start (issue 18: 8 hands on 2 cores did not start, "router did not listen" in 10 s).

The router's wait is start()'s timeout (a router starved of CPU by other hands may need longer than a
fixed 10 s), and a router that exits before it listens fails the start at once, with its own last words.
Real processes on loopback; no router is needed: the "router" here is a stand-in that exits, or listens late.
"""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from softhand.launcher import Stack, wait_port

pytestmark = pytest.mark.timeout(30)


def _listen_after(port: int, delay_s: float) -> list[str]:
    code = (f"import socket, time; time.sleep({delay_s!r}); s = socket.socket(); "
            f"s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1); s.bind(('127.0.0.1', {port:d})); s.listen(); "
            "time.sleep(30)")
    return [sys.executable, "-c", code]


def test_router_that_exits_fails_the_start_at_once_with_its_reason(endpoint, hand_id, runtime_dir):
    st = Stack(endpoint, hand_id=hand_id, services=["router"], sim=False, restart=False, out=open("/dev/null", "w"))
    st.child("router").argv = [sys.executable, "-c", "import sys; print('bind failed: address in use'); sys.exit(7)"]
    t0 = time.monotonic()
    with pytest.raises(RuntimeError) as e:
        st.start(timeout_s=20)
    took = time.monotonic() - t0
    assert "exited with code 7" in str(e.value)
    assert "address in use" in str(e.value)  # its own output says why
    assert took < 5.0, f"a dead router took {took:.1f} s to be noticed"


def test_wait_port_waits_for_a_late_listener_and_gives_up_on_a_dead_one(endpoint):
    from softhand.config import endpoint_port

    port = endpoint_port(endpoint)
    late = subprocess.Popen(_listen_after(port, 0.6))
    try:
        t0 = time.monotonic()
        assert wait_port(endpoint, 10.0, late)
        assert 0.5 < time.monotonic() - t0 < 8.0
    finally:
        late.kill()
        late.wait()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    t0 = time.monotonic()
    assert not wait_port(endpoint, 10.0, dead)
    assert time.monotonic() - t0 < 1.0
