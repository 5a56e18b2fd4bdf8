"""The bus contract: round trips, every validation error, Keys, and docs/bus.md kept in step."""

from __future__ import annotations

import math
import re
from pathlib import Path

import msgpack
import pytest

from softhand import busdoc
from softhand import contract as c
from softhand.contract import ContractError, Keys

DOC = Path(__file__).resolve().parents[1] / "docs" / "bus.md"


def samples() -> dict[type, c.Message]:
    return {
        c.SensorFrame: c.SensorFrame(7, 1_700_000_000_000_000_000, 123456, [1, 2, 3], [0, 512, 1023], [40, 41, 42],
                                     [0.5, -4.4, 106.7]),
        c.BoardStatus: c.BoardStatus(1, "up", "/tmp/x/board.pty", "sim-1", "sim-board", 1, 60, 10, 1, 30, 2, 1, 3,
                                     4, True, 5, 6, [10.0, 0.0, 85.0], [10.0, 0.0, 84.99], "boom"),
        c.FingerState: c.FingerState(2, 9, 5, 45.5, 1.25, 0.5, 0.75, 0.7, True, False, 3),
        c.FingerCmd: c.FingerCmd("force", target_n=1.5, duty_pct=None, kp=8.0, ki=60.0, source="test"),
        c.FingerDuty: c.FingerDuty(3, 9, 5, 42.0, "force", 11),
        c.FingerControl: c.FingerControl(1, 9, 5, "force", 2.0, 1.5, 0.5, 4.0, 10.0, 14.0, False, True, "", "x",
                                         1, 0, 0, 0),
        c.CalibrationModel: c.CalibrationModel(1, 2, [0.1, 0.2, 0.3], 60.0, 60.0, [10.0, 5.0, 6.0], 0.98, 0.02, 100,
                                               0.0, 120.0, 5, "free space"),
        c.SimTruth: c.SimTruth(5, 1.5, [50.0, 0.0, 0.0], [30.0, 0.0, 0.0], [40.0, 0.0, 0.0], [0.0, 0.0, 0.0], "none",
                               0.0, False, False, False, False, False, 0.0, 0.0, 0, [1, 0, 0]),
        c.SimScene: c.SimScene("eggshell", [5.0, 5.0, 10.0], 42, 3),
        c.SimAction: c.SimAction("lift-shake", 0.3, 2.0, 1),
        c.ServiceStatus: c.ServiceStatus(5, "board-io", "up", {"bad_msgs": 0, "x": 1}, {"port": "p", "lat": 0.5}),
        c.CmdVerdict: c.CmdVerdict(3, False, "target_n=9 N outside 0..5 N", "idle", 7),
    }


def test_every_message_has_a_sample():
    assert set(samples()) == set(c.ALL_MESSAGES)


@pytest.mark.parametrize("cls", c.ALL_MESSAGES, ids=lambda k: k.__name__)
def test_round_trip(cls):
    m = samples()[cls]
    data = m.encode()
    assert isinstance(data, bytes) and len(data) < c.MAX_PAYLOAD_BYTES
    back = cls.decode(data)
    assert back == m
    assert m.validate() == m
    raw = msgpack.unpackb(data)
    assert raw["v"] == c.SCHEMA_VERSION and set(raw) == {"v", *cls.SPEC}


def _dict(cls) -> dict:
    return samples()[cls].to_dict()


def _bad_value(spec: c.F):
    return {"int": "7", "float": "1.5", "bool": 1, "str": 5, "ints": 5, "floats": "x", "map": [1, 2]}[spec.kind]


FIELDS = [(cls, name, spec) for cls in c.ALL_MESSAGES for name, spec in cls.SPEC.items()]
FIELD_IDS = [f"{cls.__name__}.{name}" for cls, name, _ in FIELDS]


@pytest.mark.parametrize("cls,name,spec", FIELDS, ids=FIELD_IDS)
def test_missing_field(cls, name, spec):
    d = _dict(cls)
    del d[name]
    if spec.optional:
        if cls is c.FingerCmd:
            d["mode"] = "idle"  # force/approach/duty need their value (test_cross_field_rules)
        cls.from_dict(d)  # absent is fine
        d[name] = None
        cls.from_dict(d)  # nil is fine
    else:
        with pytest.raises(ContractError, match=name):
            cls.decode(msgpack.packb(d))
        d[name] = None
        with pytest.raises(ContractError, match="missing"):
            cls.decode(msgpack.packb(d))


@pytest.mark.parametrize("cls,name,spec", FIELDS, ids=FIELD_IDS)
def test_wrong_type(cls, name, spec):
    d = _dict(cls)
    d[name] = _bad_value(spec)
    with pytest.raises(ContractError, match="expected"):
        cls.decode(msgpack.packb(d))


NUMERIC = [(cls, n, s) for cls, n, s in FIELDS if s.kind in ("int", "float", "ints", "floats")]


@pytest.mark.parametrize("cls,name,spec", NUMERIC, ids=[f"{k.__name__}.{n}" for k, n, _ in NUMERIC])
def test_out_of_range_and_bool_is_not_a_number(cls, name, spec):
    listy = spec.kind in ("ints", "floats")
    good = _dict(cls)[name]
    n = len(good) if listy and good else 1

    def put(x):
        d = _dict(cls)
        d[name] = [x] * n if listy else x
        return msgpack.packb(d)

    if spec.lo is not None:
        with pytest.raises(ContractError, match="below minimum"):
            cls.decode(put(spec.lo - 1))
    if spec.hi is not None:
        with pytest.raises(ContractError, match="above maximum"):
            cls.decode(put(spec.hi + 1))
    with pytest.raises(ContractError, match="expected"):
        cls.decode(put(True))


FLOATS = [(cls, n, s) for cls, n, s in FIELDS if s.kind in ("float", "floats")]


@pytest.mark.parametrize("cls,name,spec", FLOATS, ids=[f"{k.__name__}.{n}" for k, n, _ in FLOATS])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
def test_not_finite(cls, name, spec, bad):
    d = _dict(cls)
    d[name] = [bad] * max(1, len(d[name] or [0])) if spec.kind == "floats" else bad
    with pytest.raises(ContractError, match="not finite"):
        cls.decode(msgpack.packb(d))


def test_float_fields_accept_ints_int_fields_refuse_floats():
    d = _dict(c.FingerDuty)
    d["duty_pct"] = 50
    assert c.FingerDuty.decode(msgpack.packb(d)).duty_pct == 50.0
    d["seq"] = 1.0
    with pytest.raises(ContractError, match="expected int"):
        c.FingerDuty.decode(msgpack.packb(d))


LENGTHS = [(cls, n, s) for cls, n, s in FIELDS if s.length is not None]


@pytest.mark.parametrize("cls,name,spec", LENGTHS, ids=[f"{k.__name__}.{n}" for k, n, _ in LENGTHS])
def test_wrong_length(cls, name, spec):
    for k in (spec.length - 1, spec.length + 1):
        d = _dict(cls)
        d[name] = [0] * k
        with pytest.raises(ContractError, match=f"expected {spec.length} items"):
            cls.decode(msgpack.packb(d))


def test_choices_and_string_limits():
    d = _dict(c.FingerCmd)
    d["mode"] = "fly"
    with pytest.raises(ContractError, match="not one of"):
        c.FingerCmd.decode(msgpack.packb(d))
    d = _dict(c.BoardStatus)
    d["last_error"] = "x" * 1025
    with pytest.raises(ContractError, match="longer than"):
        c.BoardStatus.decode(msgpack.packb(d))
    d = _dict(c.ServiceStatus)
    d["counters"] = {"a": [1]}
    with pytest.raises(ContractError, match="str -> scalar"):
        c.ServiceStatus.decode(msgpack.packb(d))
    d["counters"] = {"a": math.nan}
    with pytest.raises(ContractError, match="not finite"):
        c.ServiceStatus.decode(msgpack.packb(d))
    d["counters"] = {1: 2}
    with pytest.raises(ContractError):
        c.ServiceStatus.decode(msgpack.packb(d))


@pytest.mark.parametrize("v", [None, 0, 2, "1", "v1", [1]])
def test_wrong_schema_version(v):
    d = _dict(c.FingerDuty)
    if v is None:
        del d["v"]
    else:
        d["v"] = v
    with pytest.raises(ContractError, match="schema version"):
        c.FingerDuty.decode(msgpack.packb(d))


@pytest.mark.parametrize("v", [1.0, True])
def test_schema_version_must_be_an_int(v):
    d = _dict(c.FingerDuty)
    d["v"] = v
    with pytest.raises(ContractError, match="schema version"):
        c.FingerDuty.decode(msgpack.packb(d))


@pytest.mark.parametrize("payload", [msgpack.packb([1, 2, 3]), msgpack.packb(5), msgpack.packb("v"),
                                     msgpack.packb(None)], ids=["list", "int", "str", "nil"])
def test_non_map(payload):
    with pytest.raises(ContractError, match="must be a msgpack map"):
        c.FingerDuty.decode(payload)


@pytest.mark.parametrize("payload", [b"", b"\xc1", b"\x85\xa1v", b"\x81\xa1v\x01extra", b"\xc4\x03abc",
                                     msgpack.packb({1: 2}), msgpack.packb({"v": 1, "x": msgpack.ExtType(1, b"z")})],
                         ids=["empty", "reserved-byte", "truncated", "trailing", "bin", "int-key", "ext"])
def test_invalid_msgpack(payload):
    with pytest.raises(ContractError):
        c.FingerDuty.decode(payload)


def test_huge_payload():
    d = _dict(c.ServiceStatus)
    d["info"] = {"pad": "x" * 1000}
    huge = msgpack.packb(d) + b"\x00" * c.MAX_PAYLOAD_BYTES
    with pytest.raises(ContractError, match="exceeds"):
        c.ServiceStatus.decode(huge)
    with pytest.raises(ContractError):
        c.ServiceStatus.decode(msgpack.packb({"v": 1, "big": list(range(1000))}))


def test_cross_field_rules():
    for bad in (c.FingerCmd("force"), c.FingerCmd("approach"), c.FingerCmd("duty")):
        with pytest.raises(ContractError, match="needs"):
            bad.validate()
    c.FingerCmd("idle").validate()
    m = samples()[c.CalibrationModel]
    m.coeffs = [1.0]
    with pytest.raises(ContractError, match="coefficients"):
        m.validate()
    m = samples()[c.CalibrationModel]
    m.bend_min_deg, m.bend_max_deg = 50.0, 10.0
    with pytest.raises(ContractError, match="bend_max_deg"):
        m.validate()


def test_decode_accepts_memoryview_and_bytearray():
    data = samples()[c.FingerDuty].encode()
    assert c.FingerDuty.decode(bytearray(data)) == c.FingerDuty.decode(memoryview(data))


# ------------------------------------------------------------------ keys


def test_keys():
    k = Keys("h1")
    assert k.prefix == "softhand/h1" and k.all == "softhand/h1/**"
    assert k.sensors == "softhand/h1/board/sensors" and k.board_status == "softhand/h1/board/status"
    assert k.sim_truth == "softhand/h1/sim/truth"
    assert k.state(1) == "softhand/h1/finger/1/state"
    assert k.cmd(2) == "softhand/h1/finger/2/cmd"
    assert k.duty(3) == "softhand/h1/finger/3/duty"
    assert k.control(1) == "softhand/h1/finger/1/control"
    assert k.calibration(2) == "softhand/h1/calibration/2"
    assert k.alive("board-io") == "softhand/h1/alive/board-io" and k.alive_all == "softhand/h1/alive/*"
    assert k.status("x") == "softhand/h1/status/x" and k.status_all == "softhand/h1/status/*"
    assert k.finger_of("softhand/h1/finger/2/duty") == 2
    assert k.finger_of("softhand/h1/finger/9/duty") is None
    assert k.finger_of("softhand/h1/finger/x/duty") is None
    assert k.finger_of("softhand/h1/board/sensors") is None
    assert k.finger_of("softhand/h1/finger") is None
    assert Keys().hand == "hand0"


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "a?", "$x", "#", "@admin", "a b"])
def test_bad_hand_ids(bad):
    with pytest.raises(ValueError):
        Keys(bad)


@pytest.mark.parametrize("i", [0, 4, -1])
def test_bad_finger_numbers(i):
    k = Keys("h")
    for f in (k.state, k.cmd, k.duty, k.control, k.calibration):
        with pytest.raises(ValueError):
            f(i)


# ------------------------------------------------------------------ docs/bus.md stays in step
# (the doc's vocabulary, its type names and range wording, is softhand.busdoc's; tests/test_topics.py checks the
# whole section is what busdoc renders, these parse the tables back against the contract)


def _doc_sections() -> dict[str, str]:
    text = DOC.read_text()
    out = {}
    for block in re.split(r"^### ", text, flags=re.M)[1:]:
        out[block.split()[0]] = block
    return out


@pytest.mark.parametrize("cls", c.ALL_MESSAGES, ids=lambda k: k.__name__)
def test_bus_doc_lists_every_field(cls):
    sec = _doc_sections().get(cls.__name__)
    assert sec is not None, f"docs/bus.md has no '### {cls.__name__}' section"
    rows = {}
    for line in sec.splitlines():
        m = re.match(r"\|\s*`([a-z0-9_]+)`\s*\|(.*)\|\s*$", line)
        if m:
            rows[m.group(1)] = [x.strip() for x in m.group(2).split("|")]
    assert rows.get("v", [None])[0] == "int"
    for name, spec in cls.SPEC.items():
        assert name in rows, f"docs/bus.md {cls.__name__}: field `{name}` missing"
        typ, _unit, rng, opt = rows[name][:4]
        want = busdoc.TYPES[spec.kind]
        assert typ == want, f"{cls.__name__}.{name}: doc says {typ!r}, contract {want!r}"
        assert rng == busdoc.range_text(spec), f"{cls.__name__}.{name}: doc range {rng!r}, contract {busdoc.range_text(spec)!r}"
        assert opt == ("yes" if spec.optional else "no"), f"{cls.__name__}.{name}: optional column {opt!r}"
    extra = set(rows) - set(cls.SPEC) - {"v"}
    assert not extra, f"docs/bus.md {cls.__name__} documents fields the contract does not have: {extra}"


def test_bus_doc_lists_every_key():
    text = DOC.read_text()
    k = Keys("<hand>")
    for key in (k.sensors, k.board_status, k.sim_truth, k.sim_scene, k.sim_action):
        assert f"`{key}`" in text, key
    for leaf in ("state", "cmd", "duty", "control"):
        assert f"`softhand/<hand>/finger/<i>/{leaf}`" in text
    for key in ("calibration/<i>", "status/<service>", "alive/<service>"):
        assert f"`softhand/<hand>/{key}`" in text
