"""The bus access-control table: what each identity may put, declare and answer, and the Zenoh
`access_control` built from it (docs/decisions/0012-bus-security.md)."""

from __future__ import annotations

import os
from dataclasses import dataclass

from .contract import FINGERS
from .topics import CLIENT, TOPICS

IDENTITY_ENV = "SOFTHAND_IDENTITY"

# One row per identity: the key expressions (below `softhand/<hand>/`) it may PUT, and whether it
# may declare liveliness tokens / queryables, derived from the topic table's publishers. Every identity may subscribe and query. Anything not
# listed is denied (default deny). `router` forwards what it accepted itself, so its peers trust it.
PREFIX = "softhand/*"


@dataclass(frozen=True)
class Grant:
    puts: tuple[str, ...] = ()
    liveliness: bool = True  # may declare `alive/<name>` tokens (services, the supervisor)
    queryable: tuple[str, ...] = ()  # key expressions it may answer queries on
    doc: str = ""


#: publishers of the topic table that run under another identity's certificate (CLIENT: the CLI, scripts)
PUBLISHER_IDENTITY = {"supervisor": "operator", CLIENT: "operator", "replay": "board-io"}
DOCS = {
    "board-io": "the only writer of sensor frames and board status",
    "force-estimator": "the only writer of contact-force states",
    "sim-board": "the simulator's ground truth",
    "operator": "the supervisor and the CLI: commands and scenes",
    "recorder": "records everything, commands nothing",
    **{f"finger-controller-{i}": f"the only writer of finger {i}'s valve duty" for i in FINGERS},
    "hand-core": "board-io, force-estimator and the finger-controllers co-located in one process and one "
                 "session (decision 0025): what those five may put, together",
}
#: the identities whose rights the co-located hand-core session holds (the nodes it runs)
HAND_CORE_NODES = ("board-io", "force-estimator", *(f"finger-controller-{i}" for i in FINGERS))


def _topic_grants(publisher: str, pattern: str) -> list[tuple[str, str]]:
    """(identity, key below softhand/<hand>/) of one publisher of a topic: per finger for a controller."""
    if "{finger}" in publisher:
        return [(publisher.format(finger=i), pattern.format(finger=i)) for i in FINGERS]
    return [(PUBLISHER_IDENTITY.get(publisher, publisher), pattern.format(finger="*"))]


def _acl_table() -> dict[str, Grant]:
    """Who may put (or answer) what: the topic table's publishers (softhand.topics), each service its own status."""
    own = ("status/**",)  # every service publishes its own ServiceStatus
    puts: dict[str, list[str]] = {}
    answers: dict[str, list[str]] = {}
    for topic in TOPICS.all():
        if "{service}" in topic.pattern:  # status/<service>, alive/<service>: `own` and Grant.liveliness
            continue
        for pub in topic.publishers:
            for ident, key in _topic_grants(pub, topic.pattern):
                got = (answers if topic.queryable else puts).setdefault(ident, [])
                if key not in got:
                    got.append(key)
    for table in (puts, answers):  # hand-core: the union of its nodes' rows, derived, never listed by hand
        table["hand-core"] = list(dict.fromkeys(k for n in HAND_CORE_NODES for k in table.get(n, ())))
    unknown = (set(puts) | set(answers)) - set(DOCS)
    if unknown:
        raise ValueError(f"topic publishers without a bus identity: {sorted(unknown)}")
    t = {"router": Grant(puts=("**",), queryable=("**",), doc="forwards what its own ACL accepted")}
    t.update({ident: Grant(puts=(*puts.get(ident, ()), *own), queryable=tuple(answers.get(ident, ())), doc=doc)
              for ident, doc in DOCS.items()})
    t["viewer"] = Grant(puts=(), liveliness=False, doc="dashboards, the launcher's watch: read only")
    # test-only: its certificate is made only by ensure_credentials(harness=True) (tests, benchmarks)
    t["harness"] = Grant(puts=("**",), queryable=("**",), doc="tests that impersonate a service; never made by `up`")
    return t


ACL_TABLE: dict[str, Grant] = _acl_table()
SERVICE_IDENTITIES = tuple(k for k in ACL_TABLE if k != "harness")
ROLES = ("viewer", "operator")  # what `softhand bus-config --role` hands out
# liveliness names that run under another identity's certificate
IDENTITY_ALIASES = {"supervisor": "operator", "replay": "board-io", "launcher": "viewer", "status": "viewer"}


_default_identity: str | None = None


def set_default_identity(identity: str | None) -> None:
    """This process's identity for sessions opened without one (tests: `harness`); not inherited by children."""
    global _default_identity
    _default_identity = identity if identity is None else identity_for(identity)


def default_identity() -> str:
    """A session opened with no identity is the operator's (the CLI, the supervisor), or $SOFTHAND_IDENTITY."""
    return _default_identity or os.environ.get(IDENTITY_ENV) or "operator"


def identity_for(name: str) -> str:
    """The certificate a service or tool named `name` uses."""
    name = IDENTITY_ALIASES.get(name, name)
    if name not in ACL_TABLE:
        raise ValueError(f"no bus identity {name!r}; known: {', '.join(ACL_TABLE)}")
    return name


def acl_config() -> dict:
    """Zenoh `access_control` for every session: deny by default, ingress checked by certificate CN."""
    rules = [
        {"id": "read", "messages": ["declare_subscriber", "query", "liveliness_query", "declare_liveliness_subscriber"],
         "flows": ["ingress"], "permission": "allow", "key_exprs": ["softhand/**", "@/**"]},
        {"id": "egress", "messages": ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                                      "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"],
         "flows": ["egress"], "permission": "allow", "key_exprs": ["**"]},
    ]
    subjects: list[dict] = [{"id": "any-cert"}]  # every link is mTLS: the CA vouches for each peer
    policies = [{"rules": ["read", "egress"], "subjects": ["any-cert"]}]
    for ident, g in ACL_TABLE.items():
        sid = f"cn-{ident}"
        subjects.append({"id": sid, "cert_common_names": [ident]})
        mine = []
        if g.puts:
            rid = f"put-{ident}"
            rules.append({"id": rid, "messages": ["put"], "flows": ["ingress"], "permission": "allow",
                          "key_exprs": [p if ident in ("router", "harness") else f"{PREFIX}/{p}" for p in g.puts]})
            mine.append(rid)
        if g.liveliness:
            rid = f"alive-{ident}"
            # a liveliness query (a service checks no twin holds its name) is answered by token holders
            rules.append({"id": rid, "messages": ["liveliness_token", "reply"], "flows": ["ingress"], "permission": "allow",
                          "key_exprs": ["**"] if ident in ("router", "harness") else [f"{PREFIX}/alive/*"]})
            mine.append(rid)
        if g.queryable:
            rid = f"answer-{ident}"
            rules.append({"id": rid, "messages": ["declare_queryable", "reply"], "flows": ["ingress"],
                          "permission": "allow",
                          "key_exprs": list(g.queryable) if ident in ("router", "harness")
                          else [f"{PREFIX}/{q}" for q in g.queryable]})
            mine.append(rid)
        if mine:
            policies.append({"rules": mine, "subjects": [sid]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}
