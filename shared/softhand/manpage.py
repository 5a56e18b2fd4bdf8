"""`softhand completion bash|zsh|tcsh|man`: shell completion (shtab) and a man page, both from the parser.

Generated from `softhand.cli.build_parser()`, so they never drift from the real arguments.
"""

from __future__ import annotations

import argparse
import datetime as _dt

from . import __version__

SHELLS = ("bash", "zsh", "tcsh")


def completion(parser: argparse.ArgumentParser, shell: str) -> str:
    import shtab

    return shtab.complete(parser, shell=shell)


def _roff(text: str) -> str:
    out = (text or "").replace("\\", "\\\\").replace("-", "\\-")
    return "\n".join(("\\&" + ln) if ln.startswith((".", "'")) else ln for ln in out.splitlines())


def _opt_line(a: argparse.Action) -> str:
    if a.option_strings:
        flags = ", ".join(f"\\fB{_roff(o)}\\fR" for o in a.option_strings)
        if a.nargs != 0:
            flags += f" \\fI{_roff(a.metavar or a.dest.upper())}\\fR"
        return flags
    return f"\\fI{_roff(a.metavar or a.dest)}\\fR"


def _help(fmt: argparse.HelpFormatter, a: argparse.Action) -> str:
    try:
        return fmt._expand_help(a) if a.help else ""
    except (KeyError, TypeError, ValueError):
        return a.help or ""


def _actions(p: argparse.ArgumentParser, skip: set[str]) -> list[str]:
    fmt = p._get_formatter()
    lines = []
    for a in p._actions:
        if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction, argparse._VersionAction)):
            continue
        if a.dest in skip:
            continue
        lines += [".TP", _opt_line(a), _roff(_help(fmt, a))]
    return lines


def _commands(sub: argparse._SubParsersAction, helps: dict, common: set[str], prefix: str) -> list[str]:
    """One subsection per command, and per subcommand of a command that has them (`experiment NAME`)."""
    out: list[str] = []
    for name, p in sub.choices.items():
        out += [".SS " + _roff(prefix + name), _roff(helps.get(name) or "")]
        usage = p.format_usage().replace("usage: ", "").strip()
        out += [".PP", ".nf", _roff(usage), ".fi"]
        out += _actions(p, common)
        inner = next((a for a in p._actions if isinstance(a, argparse._SubParsersAction)), None)
        if inner is not None:
            out += _commands(inner, {c.dest: c.help for c in inner._choices_actions}, common, f"{prefix}{name} ")
    return out


def manpage(parser: argparse.ArgumentParser) -> str:
    """The whole man page (section 1) in roff."""
    date = _dt.date.today().isoformat()
    common = {a.dest for a in parser._actions if a.option_strings}
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {c.dest: c.help for c in sub._choices_actions}
    out = [f'.TH SOFTHAND 1 "{date}" "softhand {__version__}" "softhand manual"',
           ".SH NAME", f"softhand \\- {_roff(parser.description or '')}",
           ".SH SYNOPSIS", "\\fBsofthand\\fR [\\fIOPTIONS\\fR] \\fICOMMAND\\fR [\\fIARGS\\fR]",
           ".SH OPTIONS", "Accepted by every command, before or after it:"]
    out += _actions(parser, set())
    out.append(".SH COMMANDS")
    out += _commands(sub, helps, common, "")
    out += [".SH EXIT STATUS",
            ".TP", "0", "ok",
            ".TP", "1", "failed or rejected (no router, a command rejected or unanswered, status \\-\\-check unhealthy)",
            ".TP", "2", "usage or config error (unknown argument or service, bad endpoint, invalid hand file)",
            ".TP", "3", "the services an experiment needs are not running",
            ".TP", "130", "interrupted (every finger vented)",
            ".SH ENVIRONMENT",
            ".TP", "SOFTHAND_ENDPOINT", "router endpoint (default tcp/127.0.0.1:7447)",
            ".TP", "SOFTHAND_HAND", "hand config file",
            ".TP", "SOFTHAND_DATA", "data folder for calibrations and results",
            ".TP", "SOFTHAND_RUNTIME_DIR", "runtime files (the simulated board's pty link)",
            ".TP", "SOFTHAND_LOG", "log level",
            ".SH SEE ALSO", "docs/cli.md, docs/api.md, docs/bus.md in the softhand repository"]
    return "\n".join(out) + "\n"


def main(args) -> int:
    from .cli import build_parser

    parser = build_parser()
    if args.what == "man":
        print(manpage(parser), end="")
    else:
        print(completion(parser, args.what))
    return 0
