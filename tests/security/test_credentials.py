"""The credentials folder, the ACL table and the endpoint rules (no processes; fast)."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys

import pytest

from softhand import security as S

pytestmark = pytest.mark.timeout(60)


def mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


def cn(path) -> str:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    c = x509.load_pem_x509_certificate(path.read_bytes())
    return c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value


def test_first_use_creates_a_private_folder_with_one_identity_per_service(tmp_path):
    d = S.ensure_credentials(tmp_path / "a" / "keys")
    assert mode(d) == 0o700 and os.stat(d).st_uid == os.getuid()
    for ident in S.SERVICE_IDENTITIES:
        for ext in (".pem", ".key"):
            assert mode(d / f"{ident}{ext}") == 0o600, ident
        assert cn(d / f"{ident}.pem") == ident
    assert not (d / "harness.pem").exists(), "the test-only identity is never made by default"
    before = (d / "board-io.pem").read_bytes()
    S.ensure_credentials(d)  # idempotent: keeps what exists
    assert (d / "board-io.pem").read_bytes() == before


def test_refuses_a_folder_open_to_others_or_owned_by_someone_else(tmp_path):
    d = S.ensure_credentials(tmp_path / "keys")
    os.chmod(d, 0o755)
    with pytest.raises(S.CredentialsError, match="0755"):
        S.ensure_credentials(d)
    os.chmod(d, 0o700)
    os.chmod(d / "operator.key", 0o644)
    with pytest.raises(S.CredentialsError, match="operator.key"):
        S.tls_config("operator", d)
    os.chmod(d / "operator.key", 0o600)
    if os.getuid() == 0:  # CI runs as root: hand the folder to nobody
        os.chown(d, 65534, 65534)
        with pytest.raises(S.CredentialsError, match="owned by uid 65534"):
            S.ensure_credentials(d)
        os.chown(d, 0, 0)
    S.ensure_credentials(d)


def test_rotate_makes_a_new_ca_and_new_identities(tmp_path):
    d = S.ensure_credentials(tmp_path / "keys")
    old_ca, old_viewer = (d / "ca.pem").read_bytes(), (d / "viewer.key").read_bytes()
    S.rotate_credentials(d)
    assert (d / "ca.pem").read_bytes() != old_ca and (d / "viewer.key").read_bytes() != old_viewer
    assert all(mode(f) == 0o600 for f in d.iterdir())


def test_keys_cli_show_and_rotate(tmp_path):
    env = dict(os.environ, **{S.CREDS_ENV: str(tmp_path / "k")})
    r = subprocess.run([sys.executable, "-m", "softhand", "keys", "show"], env=env, capture_output=True, text=True)
    assert r.returncode == 1 and "none yet" in r.stdout
    r = subprocess.run([sys.executable, "-m", "softhand", "keys", "rotate"], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-m", "softhand", "keys", "show"], env=env, capture_output=True, text=True)
    assert r.returncode == 0 and "finger-controller-2" in r.stdout and "valid until" in r.stdout


def _allowed_puts(ident: str) -> list[str]:
    acl = S.acl_config()
    sid = next(s["id"] for s in acl["subjects"] if s.get("cert_common_names") == [ident])
    rule_ids = [r for p in acl["policies"] if sid in p["subjects"] for r in p["rules"]]
    return [k for r in acl["rules"] if r["id"] in rule_ids and "put" in r["messages"] and r["flows"] == ["ingress"]
            for k in r["key_exprs"]]


def test_acl_table_is_least_privilege():
    acl = S.acl_config()
    assert acl["enabled"] and acl["default_permission"] == "deny"
    assert _allowed_puts("viewer") == []
    assert _allowed_puts("finger-controller-2") == ["softhand/*/finger/2/duty", "softhand/*/finger/2/control",
                                                    "softhand/*/status/**"]
    assert _allowed_puts("board-io") == ["softhand/*/board/sensors", "softhand/*/board/status", "softhand/*/status/**"]
    assert "softhand/*/finger/*/state" in _allowed_puts("force-estimator")
    assert "softhand/*/sim/truth" in _allowed_puts("sim-board")
    assert {"softhand/*/finger/*/cmd", "softhand/*/sim/scene", "softhand/*/sim/action"} <= set(_allowed_puts("operator"))
    # nobody else may put a duty, a command, a sensor frame or a state
    for ident in S.ACL_TABLE:
        if ident in ("router", "harness", "hand-core"):  # hand-core: below
            continue
        for k in _allowed_puts(ident):
            assert not (k.endswith("/duty") and ident != f"finger-controller-{k.split('/')[3]}"), (ident, k)
            assert not (k.endswith("/cmd") and ident != "operator"), (ident, k)
            assert not (k.startswith("softhand/*/board") and ident != "board-io"), (ident, k)


def test_hand_core_may_put_what_its_five_nodes_may_and_nothing_else():
    """The co-located chain's one session (decision 0025) holds the union of its nodes' rows, derived."""
    from softhand.acl import HAND_CORE_NODES

    union = {k for n in HAND_CORE_NODES for k in _allowed_puts(n)}
    assert set(_allowed_puts("hand-core")) == union
    assert "softhand/*/finger/*/cmd" not in union and not any(k.startswith("softhand/*/sim/") for k in union)


def test_acl_puts_are_the_topic_tables_publishers():
    """The ACL is derived from softhand.topics: every topic's publishers may put it, nobody else (router/harness
    aside), so a topic added to the table is guarded without a second list."""
    from softhand.acl import PUBLISHER_IDENTITY
    from softhand.topics import TOPICS

    for t in TOPICS.all():
        if "{service}" in t.pattern or t.queryable:
            continue
        for i in (1, 2, 3):
            key = "softhand/*/" + t.pattern.format(finger=i if "{finger}" in t.pattern else "*")
            allowed = {ident for ident in S.ACL_TABLE if ident not in ("router", "harness", "hand-core")
                       and any(k == key or k == "softhand/*/" + t.pattern.format(finger="*") for k in _allowed_puts(ident))}
            want = {p.format(finger=i) if "{finger}" in p else PUBLISHER_IDENTITY.get(p, p) for p in t.publishers}
            assert allowed == want, (t.name, i, allowed, want)


def test_endpoint_rules(monkeypatch):
    monkeypatch.delenv(S.INSECURE_ENV, raising=False)
    assert S.secure_endpoint("tcp/127.0.0.1:7447") == "tls/127.0.0.1:7447"
    assert S.secure_endpoint("tls/192.0.2.7:7447") == "tls/192.0.2.7:7447"
    for ep in ("tcp/192.0.2.7:7447", "tcp/0.0.0.0:7447", "tcp/myhost:7447"):
        with pytest.raises(PermissionError, match="plain TCP off loopback"):
            S.secure_endpoint(ep)
    monkeypatch.setenv(S.INSECURE_ENV, "1")
    S.check_endpoint("tcp/192.0.2.7:7447")  # allowed, with a warning


def test_up_refuses_plain_tcp_off_loopback_before_starting_anything(tmp_path):
    env = dict(os.environ, SOFTHAND_RUNTIME_DIR=str(tmp_path))
    env.pop(S.INSECURE_ENV, None)
    r = subprocess.run([sys.executable, "-m", "softhand", "up", "--sim", "--endpoint", "tcp/192.0.2.7:7447"],
                       env=env, capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "plain TCP off loopback" in r.stderr, r.stderr


def test_bus_config_file_is_private_and_loads_in_plain_zenoh(tmp_path):
    import zenoh

    out = tmp_path / "viewer.json5"
    r = subprocess.run([sys.executable, "-m", "softhand", "bus-config", "--role", "viewer", "--out", str(out),
                        "--endpoint", "tcp/127.0.0.1:7447"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    assert mode(out) == 0o600
    zenoh.Config.from_file(str(out))  # parses as a plain Zenoh config
    body = json.loads(out.read_text().split("\n", 3)[3])
    assert body["connect"]["endpoints"] == ["tls/127.0.0.1:7447"]
    tls = body["transport"]["link"]["tls"]
    assert tls["enable_mtls"] and "connect_private_key_base64" in tls


def test_runtime_folder_planted_by_someone_else_is_refused(tmp_path, monkeypatch):
    from softhand.config import ConfigError, runtime_dir

    base = tmp_path / "rt"
    monkeypatch.setenv("SOFTHAND_RUNTIME_DIR", str(base))
    d = runtime_dir("h1", "tcp/127.0.0.1:7001")
    assert mode(base) & 0o022 == 0 and mode(d) & 0o022 == 0
    os.chmod(base, 0o777)  # world-writable: someone could swap board.pty for their own pty
    with pytest.raises(ConfigError, match="runtime folder"):
        runtime_dir("h1", "tcp/127.0.0.1:7001")
    os.chmod(base, 0o700)
    if os.getuid() == 0:
        os.chown(d, 65534, 65534)
        with pytest.raises(ConfigError, match="uid 65534"):
            runtime_dir("h1", "tcp/127.0.0.1:7001")


def test_the_check_skips_a_key_another_process_renames_meanwhile(tmp_path, monkeypatch):
    """`softhand up` and `softhand status` on a fresh home create the keys at once (CI 2026-12-16: `up` exited in
    its first second): a check that lists `<name>.tmp` and then finds it renamed into place must pass over it."""
    d = S.ensure_credentials(tmp_path / "keys")
    (d / "router.key.tmp").write_bytes(b"")
    os.chmod(d / "router.key.tmp", 0o600)
    real = os.lstat

    def lstat(p, *a, **k):
        if str(p).endswith(".tmp"):
            raise FileNotFoundError(p)
        return real(p, *a, **k)

    monkeypatch.setattr(S.os, "lstat", lstat)
    S.check_private_dir(d)


FIRST_USE = r"""
import sys
from softhand import security as S
S.ensure_credentials(sys.argv[1], harness=sys.argv[2] == "1")
print(open(sys.argv[1] + "/ca.pem").read().splitlines()[1])
"""


def test_many_processes_on_a_fresh_folder_share_one_ca(tmp_path):
    d = str(tmp_path / "keys")
    procs = [subprocess.Popen([sys.executable, "-c", FIRST_USE, d, str(k % 2)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for k in range(8)]
    outs = [p.communicate(timeout=60) for p in procs]
    assert all(p.returncode == 0 for p in procs), [e[-500:] for _, e in outs]
    assert len({o for o, _ in outs}) == 1, "every process sees the same CA"
