"""Checked habits: ruff, mypy and the import layers, run by the default test command.

Layers: the library `softhand` never imports `softhand_services`; no service imports another;
tests and tools import packages (softhand, softhand_services, installed ones) and helper modules
of their own folder only, never each other (no exception: no test imports tools/), never a folder
of the checkout by its name, and nobody edits sys.path.
"""

from __future__ import annotations

import ast
import functools
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LIB = REPO / "shared" / "softhand"
SERVICES = REPO / "services"

# no known crossings but one: the in-process loops tests and tools share are softhand_services.sim_board's
# (closed_loop, grasp_loop, robustness), tools/ keeps their command lines; hand-core runs the chain's own
# service classes as nodes of one process (docs/decisions/0025); hardness reads the finger length from the
# sim-board's status
ALLOWED_CROSSINGS: set[tuple[str, str]] = {("hand_core", "board_io"), ("hand_core", "force_estimator"),
                                           ("hand_core", "finger_controller")}
FOLDERS = ("shared", "services", "tools", "tests", "deploy")  # the checkout's folders: never import names
LIB_USES_SERVICE: set[tuple[str, str]] = set()  # none: `softhand doctor` and board-io share softhand.hardware


def _py(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*.py") if ".venv" not in p.parts)


@functools.cache
def _imports(path: Path) -> list[tuple[str, int]]:
    """(absolute module name, level) of every import in the file (level > 0: relative); parsed once a run."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, 0) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            out.append((node.module or "", node.level))
    return out


def _tool(name: str) -> list[str]:
    exe = Path(sys.executable).parent / name
    if not exe.exists():
        pytest.fail(f"{name} is not installed in this venv: pip install -e '.[dev]'")
    return [str(exe)]


def test_ruff_is_clean():
    p = subprocess.run(_tool("ruff") + ["check", "shared", "services", "tools", "tests"], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr


def test_mypy_is_clean_at_the_stated_level():
    p = subprocess.run(_tool("mypy"), cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr


def test_the_library_never_imports_the_services():
    bad = [f"{p.relative_to(REPO)}: {m}" for p in _py(LIB) for m, lvl in _imports(p)
           if lvl == 0 and m.split(".")[0] == "softhand_services" and (str(p.relative_to(REPO)), m) not in LIB_USES_SERVICE]
    assert not bad, bad


def test_no_service_imports_another():
    bad = []
    for svc in sorted(d for d in SERVICES.iterdir() if (d / "__init__.py").exists()):
        for p in _py(svc):
            depth = len(p.relative_to(SERVICES).parts) - 1  # 1 for services/<svc>/x.py
            for m, lvl in _imports(p):
                if lvl == 0 and m.startswith("softhand_services."):
                    other = m.split(".")[1]
                elif lvl > depth:  # climbs out of its own service
                    other = m.split(".")[0] or "?"
                else:
                    continue
                if other != svc.name and (svc.name, other) not in ALLOWED_CROSSINGS:
                    bad.append(f"{p.relative_to(REPO)}: {'.' * lvl}{m}")
    assert not bad, bad


def test_tests_and_tools_import_packages_and_their_own_helpers_only():
    local = {}
    for top in ("tests", "tools"):
        for p in _py(REPO / top):
            local.setdefault(p.stem, set()).add(p.parent)
            if p.name == "__init__.py":
                local.setdefault(p.parent.name, set()).add(p.parent.parent)
    bad = []
    for top in ("tests", "tools"):
        for p in _py(REPO / top):
            for m, lvl in _imports(p):
                head = m.split(".")[0]
                if lvl or head not in local:
                    continue
                homes = local[head]
                # pytest puts a test's own folder (and tests/ for packages in it) on sys.path; a tool's folder is
                # sys.path[0] when it runs. No exception: a test never imports a tool (what both need is a package's)
                if p.parent not in homes and not (top == "tests" and REPO / "tests" in homes):
                    bad.append(f"{p.relative_to(REPO)}: {m}")
    assert not bad, bad


def test_code_imports_packages_never_the_checkouts_folders():
    """`services.supervisor...` or `tools.x` resolve only from a checkout's root (and bypass the layers'
    package names): `softhand_services.supervisor...` is the name that works installed too."""
    bad = [f"{p.relative_to(REPO)}: {m}" for root in (LIB, SERVICES, REPO / "tests", REPO / "tools")
           for p in _py(root) for m, lvl in _imports(p) if lvl == 0 and m.split(".")[0] in FOLDERS]
    assert not bad, bad


def test_no_module_of_the_library_or_the_services_is_over_500_lines():
    """One job per file (issue 13): a module that grows past 500 lines is split, its pieces re-exported."""
    long = {str(p.relative_to(REPO)): n for root in (LIB, SERVICES) for p in _py(root)
            if (n := len(p.read_text().splitlines())) > 500}
    assert not long, long


def test_nobody_edits_sys_path():
    bad = []
    for root in (LIB, SERVICES, REPO / "tests", REPO / "tools"):
        for p in _py(root):
            if p == Path(__file__):
                continue
            text = p.read_text()
            if "sys.path.insert" in text or "sys.path.append" in text:
                bad.append(str(p.relative_to(REPO)))
    assert not bad, bad


def test_pre_commit_runs_the_same_checks():
    text = (REPO / ".pre-commit-config.yaml").read_text()
    for hook in ("ruff check", "mypy", "tests/test_checks.py"):
        assert hook in text, hook
