"""The machinery under the bus contract: field constraints, checkers and the msgpack codec.

A message is declared once, as a dataclass whose field annotations carry their
constraints: `Annotated[float, Range(0, 100), Unit("%"), "meaning"]` (a plain
string in the metadata is the field's documentation). `@message` derives from
that one declaration the field specs (`SPEC`, what decoding checks), the
compiled fast checkers, and the docs table (`softhand.busdoc`). A `StrEnum`
annotation is a string with that choice set; `X | None` is optional.
"""

from __future__ import annotations

import enum
import math
import threading
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Annotated, Any, ClassVar, Union, dataclass_transform, get_args, get_origin, get_type_hints

import msgpack

SCHEMA_VERSION = 1
MAX_PAYLOAD_BYTES = 16384


class ContractError(ValueError):
    """A payload that does not match the contract (bad msgpack, type, range or version)."""


# ------------------------------------------------------------ constraints


@dataclass(frozen=True)
class Range:
    """Inclusive bounds of a number, or of every element of a list of numbers."""

    lo: float
    hi: float


@dataclass(frozen=True)
class Unit:
    """Physical unit, for the docs (the field name carries it too: `_n`, `_pct`, `_ns`)."""

    symbol: str


@dataclass(frozen=True)
class Length:
    """Exact length of a list."""

    n: int


@dataclass(frozen=True)
class MaxLen:
    """Longest string, list or map accepted."""

    n: int


@dataclass(frozen=True)
class F:
    """Field spec derived from an annotation: kind is int|float|bool|str|ints|floats|map; lo/hi inclusive."""

    kind: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None
    length: int | None = None  # exact list length
    optional: bool = False  # may be absent or nil
    max_len: int = 256
    unit: str = ""
    doc: str = ""
    enum: type | None = None  # a StrEnum: decoded strings become its members


def _strip_optional(tp) -> tuple[Any, bool]:
    if get_origin(tp) in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(args) < len(get_args(tp)):
            return args[0], True
    return tp, False


def spec_of(name: str, tp) -> F:
    """The F of one annotation (raises TypeError on a type the contract cannot carry)."""
    tp, optional = _strip_optional(tp)
    meta: list = []
    while get_origin(tp) is Annotated:
        meta = list(tp.__metadata__) + meta
        tp = get_args(tp)[0]
        tp, opt2 = _strip_optional(tp)
        optional = optional or opt2
    kw: dict[str, Any] = {"optional": optional}
    docs = []
    for m in meta:
        if isinstance(m, Range):
            kw["lo"], kw["hi"] = m.lo, m.hi
        elif isinstance(m, Unit):
            kw["unit"] = m.symbol
        elif isinstance(m, Length):
            kw["length"] = m.n
        elif isinstance(m, MaxLen):
            kw["max_len"] = m.n
        elif isinstance(m, str):
            docs.append(m)
        else:
            raise TypeError(f"{name}: unknown constraint {m!r}")
    kw["doc"] = " ".join(docs)
    origin = get_origin(tp)
    if isinstance(tp, type) and issubclass(tp, enum.StrEnum):
        kind = "str"
        kw["choices"] = tuple(m.value for m in tp)
        kw["enum"] = tp
    elif tp is bool:
        kind = "bool"
    elif tp is int:
        kind = "int"
    elif tp is float:
        kind = "float"
    elif tp is str:
        kind = "str"
    elif origin is list and get_args(tp) in ((int,), (float,)):
        kind = "ints" if get_args(tp)[0] is int else "floats"
    elif tp is dict or origin in (dict, Mapping):
        kind = "map"
    else:
        raise TypeError(f"{name}: the contract cannot carry {tp!r}")
    return F(kind, **kw)


# ------------------------------------------------------------- validation


def _check_num(name: str, v: Any, spec: F, kind: str) -> Any:
    if kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise ContractError(f"{name}: expected int, got {type(v).__name__}")
    else:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ContractError(f"{name}: expected number, got {type(v).__name__}")
        v = float(v)
        if not math.isfinite(v):
            raise ContractError(f"{name}: {v} is not finite")
    if spec.lo is not None and v < spec.lo:
        raise ContractError(f"{name}: {v} below minimum {spec.lo}")
    if spec.hi is not None and v > spec.hi:
        raise ContractError(f"{name}: {v} above maximum {spec.hi}")
    return v if type(v) is int or kind != "int" else int(v)  # an int subclass (IntEnum) as msgpack returns it


def _check_map(name: str, v: Any, spec: F) -> dict:
    if not isinstance(v, dict):
        raise ContractError(f"{name}: expected map, got {type(v).__name__}")
    if len(v) > spec.max_len:
        raise ContractError(f"{name}: more than {spec.max_len} entries")
    out = {}
    for kk, vv in v.items():
        if not isinstance(kk, str) or not isinstance(vv, (int, float, str, bool)) and vv is not None:
            raise ContractError(f"{name}: entries must be str -> scalar")
        if isinstance(vv, float) and not math.isfinite(vv):
            raise ContractError(f"{name}.{kk}: {vv} is not finite")
        if isinstance(vv, str) and len(vv) > 1024:
            raise ContractError(f"{name}.{kk}: string longer than 1024")
        out[kk] = vv
    return out


def _check(name: str, v: Any, spec: F) -> Any:
    """The reference checker: every rule, with a specific message (the slow path)."""
    if v is None:
        if spec.optional:
            return None
        raise ContractError(f"{name}: required field is missing or nil")
    k = spec.kind
    if k in ("int", "float"):
        return _check_num(name, v, spec, k)
    if k == "bool":
        if not isinstance(v, bool):
            raise ContractError(f"{name}: expected bool, got {type(v).__name__}")
        return v
    if k == "str":
        if not isinstance(v, str):
            raise ContractError(f"{name}: expected str, got {type(v).__name__}")
        if len(v) > spec.max_len:
            raise ContractError(f"{name}: string longer than {spec.max_len}")
        if spec.choices is not None and v not in spec.choices:
            raise ContractError(f"{name}: {v!r} is not one of {', '.join(spec.choices)}")
        return spec.enum(v) if spec.enum is not None else str.__str__(v)  # a str subclass: its plain str
    if k in ("ints", "floats"):
        if not isinstance(v, (list, tuple)):
            raise ContractError(f"{name}: expected list, got {type(v).__name__}")
        if spec.length is not None and len(v) != spec.length:
            raise ContractError(f"{name}: expected {spec.length} items, got {len(v)}")
        if len(v) > spec.max_len:
            raise ContractError(f"{name}: more than {spec.max_len} items")
        ek = "int" if k == "ints" else "float"
        return [_check_num(f"{name}[{j}]", x, spec, ek) for j, x in enumerate(v)]
    if k == "map":  # flat map of str -> int|float|str|bool, for free-form counters
        return _check_map(name, v, spec)
    raise AssertionError(k)


def unpack(data: bytes | bytearray | memoryview) -> dict:
    """msgpack bytes -> dict with str keys and a matching schema version."""
    if len(data) > MAX_PAYLOAD_BYTES:
        raise ContractError(f"payload of {len(data)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        obj = msgpack.unpackb(
            bytes(data),
            raw=False,
            strict_map_key=True,
            max_str_len=4096,
            max_bin_len=0,
            max_array_len=256,
            max_map_len=128,
            max_ext_len=0,
        )
    except Exception as e:  # msgpack raises several unrelated types
        raise ContractError(f"not valid msgpack: {type(e).__name__}: {e}") from None
    if not isinstance(obj, dict):
        raise ContractError(f"payload must be a msgpack map, got {type(obj).__name__}")
    v = obj.get("v")
    if type(v) is not int or v != SCHEMA_VERSION:
        raise ContractError(f"schema version v={v!r} unsupported (this build speaks v={SCHEMA_VERSION})")
    return obj


def _finite_bounds(spec: F) -> bool:
    lo, hi = spec.lo, spec.hi
    return lo is not None and hi is not None and math.isfinite(lo) and math.isfinite(hi)


def _compile_scalar(name: str, spec: F):
    """Fast checkers for int, float and bool (None when there is none)."""
    k, lo, hi, slow = spec.kind, spec.lo, spec.hi, _check
    if k in ("int", "float") and lo is not None and hi is not None and _finite_bounds(spec):
        t = int if k == "int" else float

        def chk(v):
            if type(v) is t and lo <= v <= hi:
                return v
            return slow(name, v, spec)
        return chk
    if k == "bool":
        def chk_bool(v):
            if v is True or v is False:
                return v
            return slow(name, v, spec)
        return chk_bool
    return None


def _compile_str(name: str, spec: F):
    slow, max_len = _check, spec.max_len
    if spec.choices is not None and all(len(c) <= max_len for c in spec.choices):
        members = {c: (spec.enum(c) if spec.enum is not None else c) for c in spec.choices}
        get = members.get

        def chk(v):
            m = get(v) if type(v) is str else None
            return m if m is not None else slow(name, v, spec)
        return chk
    if spec.choices is None:
        def chk_free(v):
            if type(v) is str and len(v) <= max_len:
                return v
            return slow(name, v, spec)
        return chk_free
    return None


def _compile_list(name: str, spec: F):
    slow, lo, hi, length, max_len = _check, spec.lo, spec.hi, spec.length, spec.max_len
    if lo is None or hi is None or not _finite_bounds(spec):
        return None
    et = int if spec.kind == "ints" else float

    def chk(v):
        if type(v) is list and (len(v) == length if length is not None else len(v) <= max_len):
            for x in v:
                if type(x) is not et or not lo <= x <= hi:
                    break
            else:
                return list(v)
        return slow(name, v, spec)
    return chk


def compile_checker(name: str, spec: F):
    """A checker for one field: a fast path for the common, valid case; anything else
    goes through `_check`, which accepts and rejects exactly as before (same errors).

    The fast paths only accept what `_check` accepts with the same result: exact
    `int` / `float` / `bool` / `str` / `list` types (what msgpack decodes to), bounds
    compared directly (NaN fails every comparison, and every bound is finite so
    +-inf fails too)."""
    k = spec.kind
    if k == "str":
        chk = _compile_str(name, spec)
    elif k in ("ints", "floats"):
        chk = _compile_list(name, spec)
    else:
        chk = _compile_scalar(name, spec)
    if chk is None:
        def chk(v):
            return _check(name, v, spec)
    if spec.optional:
        inner = chk

        def chk_opt(v):
            return None if v is None else inner(v)
        return chk_opt
    return chk


_tls = threading.local()


def packb(obj) -> bytes:
    """msgpack.packb(obj, use_bin_type=True) with one Packer per thread (no per-call setup)."""
    p = getattr(_tls, "packer", None)
    if p is None:
        p = _tls.packer = msgpack.Packer(use_bin_type=True)
    return p.pack(obj)


# msgpack's own limits in `unpack`, which an in-process object never meets
_MAX_WIRE_STR_BYTES = 4096
_MAX_WIRE_ARRAY = 256
_WIRE_INT_RANGE = (-(2**63), 2**64 - 1)


def _wire_bytes_max(name: str, spec: F) -> int | None:
    """The most bytes one field can take in a payload that passes its checker, or None when its checker
    alone does not imply that `unpack` accepts it (a map, an unbounded int, a list or string over a wire
    limit): then `Message.checked` takes the wire path for that message."""
    k = spec.kind
    key = len(name.encode()) + 1
    if k == "bool":
        return key + 1
    if k == "float":
        return key + 9
    if k in ("int", "ints"):
        lo, hi = _WIRE_INT_RANGE
        if not (_finite_bounds(spec) and lo <= spec.lo and spec.hi <= hi):  # type: ignore[operator]
            return None
        if k == "int":
            return key + 9
    if k == "str":
        n = 4 * spec.max_len  # UTF-8: at most 4 bytes a character
        return key + 5 + n if n <= _MAX_WIRE_STR_BYTES else None
    if k in ("ints", "floats"):
        n = spec.length if spec.length is not None else spec.max_len
        return key + 3 + 9 * n if n <= _MAX_WIRE_ARRAY else None
    return None


def wire_exact(spec: dict[str, F]) -> bool:
    """Whether the field checkers alone accept exactly what `unpack` + the checkers accept, for any values
    msgpack can encode: every field bounded within msgpack's limits, the whole payload within
    MAX_PAYLOAD_BYTES."""
    total = 1 + 2 + 1  # map header, "v", its value
    for n, f_ in spec.items():
        b = _wire_bytes_max(n, f_)
        if b is None:
            return False
        total += b
    return total <= MAX_PAYLOAD_BYTES


# ---------------------------------------------------------------- messages


class Message:
    """Base of every bus message; declare subclasses with `@message`."""

    SPEC: ClassVar[dict[str, F]] = {}
    NAME: ClassVar[str] = ""
    ENCODING: ClassVar[str] = ""  # the Zenoh encoding of its payloads
    _names: ClassVar[tuple[str, ...]] = ()
    _checkers: ClassVar[tuple] = ()
    _positional: ClassVar[bool] = False
    _wire_exact: ClassVar[bool] = False  # `checked` need not encode (schema.wire_exact)

    def to_dict(self) -> dict:
        d: dict[str, Any] = {"v": SCHEMA_VERSION}
        for n in self._names:
            val = getattr(self, n)
            if isinstance(val, tuple):
                val = list(val)
            d[n] = val
        return d

    def encode(self) -> bytes:
        # msgpack packs a tuple exactly like a list and a StrEnum like its str
        d: dict[str, Any] = {"v": SCHEMA_VERSION}
        for n in self._names:
            d[n] = getattr(self, n)
        return packb(d)

    @classmethod
    def pack(cls, *values) -> bytes:
        """The bytes of `cls(*values).encode()` without building the instance (hot paths at 1 kHz)."""
        d: dict[str, Any] = {"v": SCHEMA_VERSION}
        for n, val in zip(cls._names, values, strict=True):
            d[n] = val
        return packb(d)

    @classmethod
    def from_dict(cls, obj: dict):
        get = obj.get
        if cls._positional:
            inst = cls(*[chk(get(n)) for n, chk in cls._checkers])
        else:
            inst = cls(**{n: chk(get(n)) for n, chk in cls._checkers})
        inst._post_validate()
        return inst

    @classmethod
    def checked(cls, obj: Message):
        """A new instance validated as `cls.decode(obj.encode())` would be, without msgpack: the same
        compiled checkers and `_post_validate` on the object's fields, so the same ContractError, the same
        values and types (a tuple becomes a new list, an int in a float field a float, a string its enum),
        and no list shared with `obj`. LocalHop hands a subscriber the publisher's message this way: the
        in-process hop skips the codec, not the checks (docs/decisions/0029, revision). A message type
        whose checkers do not imply msgpack's limits (a map field, say) takes the codec."""
        if type(obj) is not cls:
            raise ContractError(f"expected {cls.__name__}, got {type(obj).__name__}")
        if not cls._wire_exact:
            return cls.decode(obj.encode())
        if cls._positional:
            inst = cls(*[chk(getattr(obj, n)) for n, chk in cls._checkers])
        else:
            inst = cls(**{n: chk(getattr(obj, n)) for n, chk in cls._checkers})
        inst._post_validate()
        return inst

    @classmethod
    def decode(cls, data):
        return cls.from_dict(unpack(data))

    def validate(self):
        """Check an instance built in-process against its own SPEC (raises ContractError)."""
        return type(self).from_dict(self.to_dict())

    def _post_validate(self) -> None:
        pass


M = typing.TypeVar("M", bound=type[Message])


@dataclass_transform(field_specifiers=(field,))
def message(cls: M) -> M:
    """Make `cls` a dataclass and derive its SPEC, checkers and encoding from its annotations."""
    cls = dataclass(cls)  # type: ignore[assignment]
    hints = get_type_hints(cls, include_extras=True)
    names = tuple(f_.name for f_ in fields(cls))  # type: ignore[arg-type]
    cls.SPEC = {n: spec_of(f"{cls.__name__}.{n}", hints[n]) for n in names}
    cls.NAME = cls.__name__
    cls.ENCODING = f"application/msgpack;softhand/{cls.__name__}/v{SCHEMA_VERSION}"
    cls._names = names
    cls._checkers = tuple((n, compile_checker(n, s)) for n, s in cls.SPEC.items())
    cls._positional = True
    cls._wire_exact = wire_exact(cls.SPEC)
    return cls
