"""Bus security: per-service mTLS identities, the access-control table, Zenoh config fragments.

Why mTLS and not user/password: Zenoh's ACL needs to know who is on the other end
of a link in BOTH directions. With `transport/auth/usrpwd` only the accepting side
learns the connector's user name (zenoh-transport `recv_open_syn`), so on a peer
link one side sees an anonymous subject. A TLS link with `enable_mtls` gives each
side the other's certificate common name, so every session (router and peers) can
enforce the same table on its ingress (docs/decisions/0012-bus-security.md).

Layout of the credentials folder (`credentials_dir()`, 0700, files 0600):
`ca.pem` `ca.key` (the private CA that signs every identity) and one
`<identity>.pem` / `<identity>.key` per identity. The common name of each
certificate is its identity; `ACL_TABLE` says what each identity may put.
"""

from __future__ import annotations

import base64
import datetime
import fcntl
import json
import logging
import os
import stat
import sys
from contextlib import contextmanager
from pathlib import Path

from .acl import (
    ACL_TABLE,
    IDENTITY_ALIASES,
    IDENTITY_ENV,
    PREFIX,
    ROLES,
    SERVICE_IDENTITIES,
    Grant,
    acl_config,
    default_identity,
    identity_for,
    set_default_identity,
)

log = logging.getLogger("softhand.security")

INSECURE_ENV = "SOFTHAND_INSECURE"
CREDS_ENV = "SOFTHAND_CREDENTIALS_DIR"

# the access-control table lives in acl.py; these names are re-exported for the callers of security
__all__ = ["ACL_TABLE", "IDENTITY_ALIASES", "IDENTITY_ENV", "PREFIX", "ROLES", "SERVICE_IDENTITIES", "Grant",
           "acl_config", "default_identity", "identity_for", "set_default_identity"]


# ------------------------------------------------------------ modes and endpoints
def insecure() -> bool:
    """True when the plain-TCP development mode was asked for (`--insecure`, env SOFTHAND_INSECURE=1)."""
    return os.environ.get(INSECURE_ENV, "").strip().lower() in ("1", "true", "yes", "on")


def warn_insecure(what: str = "softhand") -> None:
    msg = (f"{what}: INSECURE bus (plain TCP, no authentication, no access control): any local user "
           "can open the valves. Use it only for development on a machine you alone use.")
    print(f"WARNING: {msg}", file=sys.stderr, flush=True)


def is_loopback_endpoint(endpoint: str) -> bool:
    """`tcp/127.0.0.1:7447` -> True. Names and 0.0.0.0 are not loopback."""
    import ipaddress

    try:
        host = endpoint.split("/", 1)[1].rsplit(":", 1)[0].strip("[]")
        return ipaddress.ip_address(host).is_loopback
    except (IndexError, ValueError):
        return False


def secure_endpoint(endpoint: str) -> str:
    """A loopback `tcp/` endpoint becomes `tls/` on the same address (zero set-up on one machine).

    Off loopback the user must say `tls/` (or `quic/`) themselves: a plain `tcp/` there is refused
    (check_endpoint), so nobody believes a LAN link is plain when it is not, or the reverse.
    """
    if endpoint.startswith("tcp/"):
        check_endpoint(endpoint)
        return "tls/" + endpoint[4:]
    return endpoint


def check_endpoint(endpoint: str) -> None:
    """Refuse plain TCP/UDP off loopback unless the insecure mode was asked for (then warn)."""
    if endpoint.startswith(("tcp/", "udp/")) and not is_loopback_endpoint(endpoint):
        if not insecure():
            raise PermissionError(
                f"{endpoint}: plain TCP off loopback would expose the valves to the network: use "
                f"tls/{endpoint.split('/', 1)[1]} (mutual TLS with the bus certificates; docs/security.md), "
                "or pass --insecure to accept the risk")
        log.warning("%s: plain TCP off loopback (--insecure): anyone on that network can command the hand", endpoint)


# ------------------------------------------------------------ the credentials folder
def credentials_dir() -> Path:
    """Where the bus identities live: $SOFTHAND_CREDENTIALS_DIR, else the user's data folder."""
    env = os.environ.get(CREDS_ENV)
    if env:
        return Path(env)
    base = os.environ.get("XDG_DATA_HOME") or os.path.join(os.path.expanduser("~"), ".local", "share")
    return Path(base) / "softhand" / "bus-keys"


class CredentialsError(RuntimeError):
    pass


def check_private_dir(d: Path) -> None:
    """The folder must be ours and closed to group and others, each file too (a 0644 key is a leaked key)."""
    st = os.lstat(d)
    if not stat.S_ISDIR(st.st_mode):
        raise CredentialsError(f"{d}: not a directory (a symlink or file is refused)")
    if st.st_uid != os.getuid():
        raise CredentialsError(f"{d}: owned by uid {st.st_uid}, not by you (uid {os.getuid()}): refusing it")
    if st.st_mode & 0o077:
        raise CredentialsError(f"{d}: mode {stat.S_IMODE(st.st_mode):04o} lets others in; "
                               f"expected 0700 (chmod 700 {d}, then `softhand keys rotate`)")
    for f in d.iterdir():
        if f.name.startswith(".") and f.name != ".lock":
            continue
        try:
            fs = os.lstat(f)
        except FileNotFoundError:  # another process's `<name>.tmp`, renamed into place meanwhile
            continue
        if fs.st_uid != os.getuid() or (stat.S_ISREG(fs.st_mode) and fs.st_mode & 0o077) or stat.S_ISLNK(fs.st_mode):
            raise CredentialsError(f"{f}: must be a regular file owned by you with mode 0600 "
                                   f"(is {stat.S_IMODE(fs.st_mode):04o}, uid {fs.st_uid})")


def _write_private(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


@contextmanager
def _locked(d: Path):
    fd = os.open(d / ".lock", os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _make_dir(d: Path) -> None:
    if not d.exists():
        d.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        try:
            os.mkdir(d, 0o700)
        except FileExistsError:
            pass
    check_private_dir(d)


# ------------------------------------------------------------ certificates (cryptography)
CERT_DAYS = 825  # rotate with `softhand keys rotate`; the CA lives a little longer


def _new_key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _pem_cert(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def _make_ca():
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import NameOID

    key = _new_key()
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"softhand bus CA ({os.uname().nodename})")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=CERT_DAYS + 30))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .sign(key, hashes.SHA256()))
    return key, cert


def _make_leaf(identity: str, ca_key, ca_cert, hosts: tuple[str, ...] = ()):
    """A certificate whose common name is the identity, valid as TLS server and client (peers are both)."""
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = _new_key()
    sans: list = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    for h in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            sans.append(x509.DNSName(h))
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, identity)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=CERT_DAYS))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    return key, cert


def _load_ca(d: Path):
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    key = serialization.load_pem_private_key((d / "ca.key").read_bytes(), password=None)
    return key, x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())


def _identities(harness: bool) -> list[str]:
    return list(SERVICE_IDENTITIES) + (["harness"] if harness else [])


def ensure_credentials(d: Path | None = None, harness: bool = False, hosts: tuple[str, ...] = ()) -> Path:
    """Create what is missing (first `softhand up`); check what exists. Safe to call from many processes."""
    d = Path(d or credentials_dir())
    _make_dir(d)
    with _locked(d):
        if (d / "ca.pem").exists() and not (d / "ca.key").exists():
            # a host that got its identities copied from the host that holds the CA (docs/security.md)
            missing = [i for i in _identities(harness) if not (d / f"{i}.pem").exists()]
            if missing:
                log.info("%s holds no CA key: identities %s are not on this host", d, ", ".join(missing))
            check_private_dir(d)
            return d
        if not (d / "ca.pem").exists():
            ca_key, ca_cert = _make_ca()
            _write_private(d / "ca.key", _pem_key(ca_key))
            _write_private(d / "ca.pem", _pem_cert(ca_cert))
            for ident in ACL_TABLE:  # certificates of an older CA are useless now
                for ext in (".pem", ".key"):
                    (d / f"{ident}{ext}").unlink(missing_ok=True)
            log.info("created the bus CA in %s", d)
        ca = None
        for ident in _identities(harness):
            if (d / f"{ident}.pem").exists() and (d / f"{ident}.key").exists():
                continue
            ca = ca or _load_ca(d)
            key, cert = _make_leaf(ident, *ca, hosts=hosts)
            _write_private(d / f"{ident}.key", _pem_key(key))
            _write_private(d / f"{ident}.pem", _pem_cert(cert))
        check_private_dir(d)  # under the lock: never beside another process's half-written key
    return d


def rotate_credentials(d: Path | None = None, harness: bool | None = None, hosts: tuple[str, ...] = ()) -> Path:
    """A new CA and new identities; the old ones stop working at the next link (restart the stack)."""
    d = Path(d or credentials_dir())
    _make_dir(d)
    if harness is None:
        harness = (d / "harness.pem").exists()
    with _locked(d):
        for f in d.iterdir():
            if f.suffix in (".pem", ".key"):
                f.unlink()
    return ensure_credentials(d, harness=harness, hosts=hosts)


def identity_files(identity: str, d: Path | None = None) -> dict[str, Path]:
    d = Path(d or credentials_dir())
    files = {"ca": d / "ca.pem", "cert": d / f"{identity}.pem", "key": d / f"{identity}.key"}
    missing = [str(p) for p in files.values() if not p.exists()]
    if missing:
        raise CredentialsError(f"no bus credentials for {identity!r} ({', '.join(missing)} missing): "
                               "run `softhand up` once or `softhand keys rotate`")
    return files


# ------------------------------------------------------------ Zenoh config fragments
def tls_config(identity: str, d: Path | None = None, inline: bool = False) -> dict:
    """`transport/link/tls` for one identity: mTLS both ways, our CA only.

    verify_name_on_connect is off: peers learn each other's locators by gossip (an
    address, not a name), and who is on the other end is decided by the certificate's
    common name, which our CA alone signs and the ACL checks.
    """
    d = Path(d or credentials_dir())
    check_private_dir(d)
    f = identity_files(identity, d)
    tls: dict = {"enable_mtls": True, "verify_name_on_connect": False, "close_link_on_expiration": True}
    if inline:
        b64 = {k: base64.b64encode(p.read_bytes()).decode() for k, p in f.items()}
        tls.update(root_ca_certificate_base64=b64["ca"], listen_certificate_base64=b64["cert"],
                   listen_private_key_base64=b64["key"], connect_certificate_base64=b64["cert"],
                   connect_private_key_base64=b64["key"])
    else:
        tls.update(root_ca_certificate=str(f["ca"]), listen_certificate=str(f["cert"]),
                   listen_private_key=str(f["key"]), connect_certificate=str(f["cert"]),
                   connect_private_key=str(f["key"]))
    return tls


def config_endpoints(cfg, key: str) -> list[str]:
    """The endpoints a config really uses for its mode (Zenoh's defaults are per mode: {router: [...], ...})."""
    try:
        v = json.loads(cfg.get_json(key))
        mode = json.loads(cfg.get_json("mode")) or "peer"
    except Exception:
        return []
    if isinstance(v, dict):
        v = v.get(mode, [])
    return [v] if isinstance(v, str) else list(v or [])


def apply_security(cfg, identity: str, d: Path | None = None) -> None:
    """Give a zenoh.Config its identity and the access-control table, and upgrade loopback tcp/ to tls/."""
    for key in ("listen/endpoints", "connect/endpoints"):
        eps = [secure_endpoint(e) for e in config_endpoints(cfg, key)]
        for ep in eps:
            if not ep.startswith(("tls/", "quic/")):
                raise PermissionError(f"{ep}: the secure bus speaks only tls/ or quic/ (or pass --insecure)")
        cfg.insert_json5(key, json.dumps(eps))
    cfg.insert_json5("transport/link/tls", json.dumps(tls_config(identity, d)))
    cfg.insert_json5("access_control", json.dumps(acl_config()))


def client_config(role: str, endpoint: str, d: Path | None = None) -> dict:
    """A whole Zenoh client config for an outside program (`softhand bus-config`), credentials inline."""
    if role not in ROLES:
        raise ValueError(f"role {role!r}: expected one of {', '.join(ROLES)}")
    return {
        "mode": "client",
        "connect": {"endpoints": [secure_endpoint(endpoint)]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": tls_config(role, d, inline=True)}},
        "access_control": acl_config(),
    }


def write_client_config(role: str, endpoint: str, out: Path, d: Path | None = None) -> Path:
    """Write it 0600: the file holds a private key."""
    text = (f"// softhand bus config for the {role!r} role (written by `softhand bus-config`).\n"
            "// It holds a private key: keep it 0600, hand it only to whom you would give that role.\n"
            "// Load it with zenoh.Config.from_file(PATH). Revoke with `softhand keys rotate`.\n"
            + json.dumps(client_config(role, endpoint, d), indent=2) + "\n")
    out = Path(out)
    _write_private(out, text.encode())
    return out


# ------------------------------------------------------------ commands (softhand keys, softhand bus-config)
def keys_command(args) -> int:
    d = credentials_dir()
    hosts = tuple(args.host)
    if args.action == "rotate":
        rotate_credentials(d, hosts=hosts)
        print(f"new bus CA and identities in {d}; restart running stacks and re-issue bus-config files "
              "(the old ones are refused from now on)")
    elif args.action == "create":
        ensure_credentials(d, hosts=hosts)
        print(d)
    else:
        if not d.exists():
            print(f"{d}: none yet (the first `softhand up` creates them)")
            return 1
        check_private_dir(d)
        from cryptography import x509

        print(f"{d} (mode 0700, owner uid {os.getuid()})")
        for f in sorted(d.glob("*.pem")):
            c = x509.load_pem_x509_certificate(f.read_bytes())
            print(f"  {f.stem:22} valid until {c.not_valid_after_utc:%Y-%m-%d}")
    return 0


def bus_config_command(args) -> int:
    if insecure():
        raise PermissionError("bus-config writes credentials for the secure bus; drop --insecure")
    ensure_credentials()
    out = write_client_config(args.role, args.endpoint, Path(args.out))
    print(f"wrote {out} ({args.role}; holds a private key, mode 0600). "
          f"Load it with zenoh.Config.from_file({str(out)!r}).")
    return 0


def use_private_harness_credentials() -> Path:
    """For tests and benchmarks that start their own stacks: a fresh credentials folder for this process
    and its children (unless $SOFTHAND_CREDENTIALS_DIR is set), with the test-only `harness` identity as
    this process's default, so it can feed services fake data. Removed at exit if it made one."""
    import atexit
    import shutil
    import tempfile

    if not os.environ.get(CREDS_ENV):
        d = tempfile.mkdtemp(prefix="softhand-keys-")  # 0700
        os.environ[CREDS_ENV] = d
        atexit.register(shutil.rmtree, d, True)
    ensure_credentials(harness=True)
    set_default_identity("harness")
    return credentials_dir()
