"""Typed options: a dataclass field declares a command-line option once (default, unit, help, choices).

    @dataclass(kw_only=True)
    class StepResponseConfig(ExperimentConfig):
        reps: int = opt(5, "force-step repetitions per gain profile")

`add_options(parser, cls)` turns every field into an argparse option (`--reps`, or the
field's own `flags`), with the default in the help; `from_namespace(cls, ns)` builds the
dataclass from what argparse parsed; `coerce` (called from `__post_init__`) parses a
comma-list string given in code the way the command line parses it, and checks choices,
so a config built by a test or by `experiment all` is checked like one typed in a shell.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import types
import typing
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Opt:
    """What a field says about its option; `field.metadata["opt"]`."""

    help: str
    unit: str = ""  # shown as the metavar (N, mm, kPa, %, s) unless `metavar` says otherwise
    flags: tuple[str, ...] = ()  # the option's spellings (default: --field-name)
    metavar: str | None = None
    choices: tuple | None = None
    parse: Callable[[str], Any] | None = None  # text -> value (comma lists)


def opt(default: Any, help: str, *, unit: str = "", flags: Sequence[str] = (), metavar: str | None = None,
        choices: Iterable | None = None, parse: Callable[[str], Any] | None = None) -> Any:
    """A dataclass field that is also a command-line option."""
    meta = Opt(help, unit, tuple(flags), metavar, tuple(choices) if choices is not None else None, parse)
    return field(default=default, metadata={"opt": meta})


class OptionError(argparse.ArgumentTypeError, ValueError):
    """A bad option value: argparse prints it as a usage error, code that builds a config gets a ValueError."""


def comma_list(kind: Callable[[str], Any]) -> Callable[[str], tuple]:
    """Parser of 'a,b,c' into a tuple of kind(a), kind(b), kind(c) (blank parts skipped)."""
    def parse(text: str) -> tuple:
        try:
            return tuple(kind(x.strip()) for x in str(text).split(",") if x.strip())
        except ValueError as e:
            raise OptionError(f"{text!r}: {e}") from None
    parse.__name__ = f"comma-list of {getattr(kind, '__name__', 'values')}"
    return parse


def options_of(cls: type) -> list[tuple[dataclasses.Field, Opt]]:
    """The fields of `cls` that are options, in declaration order (base classes first)."""
    return [(f, f.metadata["opt"]) for f in dataclasses.fields(cls) if "opt" in f.metadata]


def _kind(cls: type, name: str) -> Any:
    """The field's type without `| None`."""
    t = typing.get_type_hints(cls)[name]
    if isinstance(t, types.UnionType) or typing.get_origin(t) is typing.Union:
        args = [a for a in typing.get_args(t) if a is not type(None)]
        t = args[0] if len(args) == 1 else t
    return t


def _choices(cls: type, f: dataclasses.Field, o: Opt) -> tuple | None:
    if o.choices is not None:
        return o.choices
    t = _kind(cls, f.name)
    if isinstance(t, type) and issubclass(t, enum.Enum):
        return tuple(m.value for m in t)
    return None


def _shown(v: Any) -> Any:
    """A default as the help shows it: tuples as the comma list one would type."""
    if isinstance(v, tuple):
        return ",".join(f"{x:g}" if isinstance(x, float) else str(x) for x in v)
    return v.value if isinstance(v, enum.Enum) else v


def add_options(p: argparse.ArgumentParser | argparse._ArgumentGroup, cls: type, *, suppress: bool = False,
                only: Iterable[str] | None = None, skip: Iterable[str] = ()) -> None:
    """One argparse option per option field of `cls` (`only` / `skip`: by field name).

    suppress: leave an option out of the namespace when not given (the bus-and-hand options, given at
    the top level or after the subcommand; `cli.with_defaults` fills them)."""
    want = set(only) if only is not None else None
    for f, o in options_of(cls):
        if (want is not None and f.name not in want) or f.name in skip:
            continue
        flags = o.flags or (f"--{f.name.replace('_', '-')}",)
        default = argparse.SUPPRESS if suppress else f.default
        help_text = o.help
        shown = _shown(f.default)
        if not suppress and shown not in (None, False, "") and "default" not in help_text:
            help_text += f" (default: {shown})"
        help_text = help_text.replace("%", "%%")
        kind = _kind(cls, f.name)
        if kind is bool:
            p.add_argument(*flags, dest=f.name, action="store_true", default=default, help=help_text)
            continue
        choices = _choices(cls, f, o)
        conv = o.parse or (kind if kind in (int, float) else str)
        metavar = o.metavar or (o.unit.upper() if o.unit and choices is None else None)
        p.add_argument(*flags, dest=f.name, type=conv, default=default, choices=choices, metavar=metavar,
                       help=help_text)


def from_namespace(cls: type, ns: argparse.Namespace | dict, **over: Any) -> Any:
    """`cls` from the parsed options (fields not in `ns` keep their defaults), then `over`."""
    d = vars(ns) if isinstance(ns, argparse.Namespace) else dict(ns)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    return cls(**{**{k: v for k, v in d.items() if k in names}, **over})


def coerce(obj: Any) -> None:
    """In __post_init__: comma-list strings parsed as on the command line, lists made tuples, choices checked."""
    cls = type(obj)
    for f, o in options_of(cls):
        v = obj.__dict__[f.name]
        if isinstance(v, str) and o.parse is not None:
            v = o.parse(v)
        elif isinstance(v, list):
            v = tuple(v)
        choices = _choices(cls, f, o)
        if choices is not None and v is not None and v not in choices:
            raise OptionError(f"{f.name.replace('_', '-')} {v!r}: expected one of {', '.join(map(str, choices))}")
        object.__setattr__(obj, f.name, v)
