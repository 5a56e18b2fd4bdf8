"""Typed experiment configs (softhand.experiment_config): one declaration per option, the CLI built from it.

Parsing only, no processes: a second for the file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import re
from pathlib import Path

import pytest

from softhand.cli import build_parser, with_defaults
from softhand.experiment_config import (
    AllConfig,
    ExperimentConfig,
    SafeGraspConfig,
    SingleFingerConfig,
    StepResponseConfig,
    config_class,
    part_config,
)
from softhand.options import opt, options_of
from softhand.registry import EXPERIMENTS

pytestmark = pytest.mark.timeout(30)

ROOT = Path(__file__).resolve().parents[1]


def _help(argv: list[str]) -> str:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), pytest.raises(SystemExit):
        build_parser().parse_args([*argv, "--help"])
    return buf.getvalue()


def _config(argv: list[str]) -> ExperimentConfig:
    ns = with_defaults(build_parser().parse_args(argv))
    return config_class(ns.name).from_namespace(ns)


def test_each_experiment_help_lists_only_its_own_options():
    own = {n: {f.name for f, _ in options_of(c)} - {f.name for f, _ in options_of(ExperimentConfig)}
           for n, c in ExperimentConfig.REGISTRY.items()}
    for name, names in own.items():
        text = _help(["experiment", name])
        for n in names:
            assert f"--{n.replace('_', '-')}" in text, (name, n)
        for other in set().union(*own.values()) - names:
            assert not re.search(rf"--{other.replace('_', '-')}\b", text), (name, other)
    assert "--objects" in _help(["experiment", "safe-grasp"]) and "(default: 4,3,2,1.5,1,0.5)" in _help(
        ["experiment", "safe-grasp"]).replace("\n", " ").replace("  ", "")


def test_an_option_of_another_experiment_is_a_usage_error():
    with contextlib.redirect_stderr(io.StringIO()), pytest.raises(SystemExit) as e:
        build_parser().parse_args(["experiment", "step-response", "--objects", "eggshell"])
    assert e.value.code == 2


def test_the_command_line_defaults_are_the_declared_defaults():
    for name, cls in ExperimentConfig.REGISTRY.items():
        got = _config(["experiment", name])
        want = cls(endpoint=got.endpoint)  # the endpoint default comes from the environment
        assert got == want, name
        assert EXPERIMENTS[name].config is cls and cls.name == name


def test_flags_reach_typed_fields():
    c = _config(["experiment", "safe-grasp", "--objects", "eggshell,paper-cup", "--forces", "2,1", "--trials", "3",
                 "--baseline", "fixed", "--baseline-duty", "35", "--sim", "--log", "debug"])
    assert isinstance(c, SafeGraspConfig)
    assert (c.objects, c.forces, c.trials, c.baseline, c.baseline_duty) == (("eggshell", "paper-cup"), (2.0, 1.0),
                                                                            3, "fixed", 35.0)
    assert c.sim is True and c.log == "DEBUG"
    s = _config(["experiment", "step-response", "--finger", "2", "--reps", "1", "--parallel-profiles"])
    assert (s.finger, s.reps, s.parallel_profiles) == (2, 1, True)
    with pytest.raises(ValueError):
        SafeGraspConfig(objects="teacup")
    with pytest.raises(ValueError):
        StepResponseConfig(finger=4)


def test_all_builds_each_parts_config_and_rejects_an_undeclared_override():
    a = AllConfig(sim=True, seed=5, reps=2, trials=3, finger=1)
    step = part_config("step-response", a, reps=a.reps, finger=a.finger)
    assert isinstance(step, StepResponseConfig) and (step.reps, step.finger, step.seed, step.sim) == (2, 1, 5, True)
    sg = part_config("safe-grasp", a, trials=a.trials, objects=None)
    assert sg.trials == 3 and sg.objects == SafeGraspConfig().objects  # None: the part's own default
    with pytest.raises(ValueError, match="no option reps"):
        part_config("safe-grasp", a, reps=2)


def test_adding_an_option_is_one_field():
    """A config registered here (and removed again) gets its subcommand, flag, default and help from one field."""

    @ExperimentConfig.register("probe-test", module="probe_test", help="a probe")
    @dataclasses.dataclass(kw_only=True)
    class ProbeConfig(SingleFingerConfig):
        squeeze_n: float = opt(1.5, "how hard to squeeze", unit="N")

    try:
        assert "--squeeze-n N" in _help(["experiment", "probe-test"]) and "(default: 1.5)" in _help(
            ["experiment", "probe-test"])
        c = _config(["experiment", "probe-test", "--squeeze-n", "2.5", "--finger", "1"])
        assert isinstance(c, ProbeConfig) and (c.squeeze_n, c.finger) == (2.5, 1)
    finally:
        del ExperimentConfig.REGISTRY["probe-test"]


def test_no_namespace_attribute_guessing_in_the_code():
    """The configs are typed: nothing reads the command line through getattr(args, ...) with a fallback."""
    pat = re.compile(r"getattr\((args|self\.args|a|base|ns|self\.sup\.args), ")  # the command line's namespaces
    hits = [f"{p.relative_to(ROOT)}:{i}" for d in ("shared", "services") for p in (ROOT / d).rglob("*.py")
            for i, line in enumerate(p.read_text().splitlines(), 1) if pat.search(line)]
    assert not hits, hits
