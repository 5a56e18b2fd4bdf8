"""The wheel, installed into a fresh venv outside the repository, works as a user would run it.

Builds the wheel from the working tree (tracked and new files), installs it into a venv
in a cache folder (the dependencies are installed once per dependency list; the wheel
itself is reinstalled every run), then from a folder under /tmp with a fresh HOME:
`softhand --version`, `softhand up --sim` + `softhand status --check` + the README's
Python example, and a short `softhand experiment contact-switch --sim`; and checks that
nothing was written into site-packages and that results and calibrations went to the
user data folder.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from softhand.testing import free_port

REPO = Path(__file__).resolve().parents[2]
# extended: builds the wheel and a fresh venv (tens of seconds); CI runs it in its second step
pytestmark = [pytest.mark.package, pytest.mark.extended, pytest.mark.timeout(400)]


def _cache_dir() -> Path:
    base = os.environ.get("SOFTHAND_TEST_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "softhand-tests")
    return Path(base)


def _source_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO, capture_output=True,
                         check=True).stdout.decode()
    return [f for f in out.split("\0") if f and (REPO / f).is_file()]


def _setuptools_ok() -> bool:
    try:
        import setuptools
    except ImportError:
        return False
    return int(setuptools.__version__.split(".")[0]) >= 68


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("needs a git checkout to know the source files")
    src = tmp_path_factory.mktemp("src")
    for f in _source_files():
        (src / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / f, src / f)
    dist = tmp_path_factory.mktemp("dist")
    # the dev venv's setuptools when it is new enough (tools/dev installs it): no download, ~3 s
    isolation = ["--no-build-isolation"] if _setuptools_ok() else []
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "--disable-pip-version-check",
                        *isolation, "-w", str(dist), str(src)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    (whl,) = dist.glob("softhand-*.whl")
    return whl


@pytest.fixture(scope="module")
def venv(wheel):
    """A venv outside the repository with the wheel installed (deps cached per dependency list).

    Held under an exclusive lock until the module's tests are done: two test runs on one
    machine (two worktrees) take turns instead of reinstalling under each other.
    """
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    key = hashlib.sha1(repr((sys.version_info[:2], meta["dependencies"])).encode()).hexdigest()[:12]
    v = _cache_dir() / f"venv-{key}"
    v.parent.mkdir(parents=True, exist_ok=True)
    with open(v.parent / f"venv-{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield _prepare(v, wheel)


def _prepare(v: Path, wheel: Path) -> Path:
    py = v / "bin" / "python"
    pip = [str(py), "-m", "pip", "install", "-q", "--disable-pip-version-check"]
    if not (v / ".deps-ok").exists():
        shutil.rmtree(v, ignore_errors=True)
        subprocess.run([sys.executable, "-m", "venv", str(v)], check=True, timeout=120)
        r = subprocess.run(pip + [str(wheel)], capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, r.stdout + r.stderr
        (v / ".deps-ok").touch()
    # a clean copy of this build: no file left over from an earlier run or version
    subprocess.run([str(py), "-m", "pip", "uninstall", "-y", "-q", "softhand"], capture_output=True, timeout=120)
    for leftover in (v / "lib").glob("python3*/site-packages/softhand*"):
        shutil.rmtree(leftover, ignore_errors=True)
    r = subprocess.run(pip + ["--no-deps", "--force-reinstall", str(wheel)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    return v


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    out = {}
    for dirpath, _dirs, files in os.walk(root):
        for f in files:
            p = os.path.join(dirpath, f)
            try:
                st = os.stat(p)
            except FileNotFoundError:
                continue
            out[os.path.relpath(p, root)] = (st.st_size, st.st_mtime_ns)
    return out


def readme_example() -> str:
    text = (REPO / "README.md").read_text()
    m = re.search(r"<!-- readme-example:[^>]*-->\s*```python\n(.*?)```", text, re.S)
    assert m, "README.md has no marked Python example"
    return m.group(1)


def test_readme_example_is_about_ten_lines():
    lines = [ln for ln in readme_example().splitlines() if ln.strip()]
    assert 5 <= len(lines) <= 12, len(lines)


def test_wheel_runs_outside_the_repository(venv, tmp_path):
    bindir = venv / "bin"
    site = Path(subprocess.run([str(bindir / "python"), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    work = tmp_path / "work"
    home = tmp_path / "home"
    work.mkdir()
    home.mkdir()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {"PATH": f"{bindir}:/usr/local/bin:/usr/bin:/bin", "HOME": str(home), "LANG": "C.UTF-8",
           "SOFTHAND_RUNTIME_DIR": str(tmp_path / "rt"), "SOFTHAND_ENDPOINT": endpoint,
           "SOFTHAND_NICE": os.environ.get("SOFTHAND_NICE", "-10")}
    before = _snapshot(site)

    def run(*argv, timeout=60, check=True):
        r = subprocess.run(list(argv), cwd=work, env=env, capture_output=True, text=True, timeout=timeout)
        if check:
            assert r.returncode == 0, f"{argv}: rc {r.returncode}\n{r.stdout}\n{r.stderr}"
        return r

    # the library is the installed one, reading its bundled files
    r = run("python", "-c", "import softhand, softhand.paths as p; print(softhand.__file__);"
                            " print(p.source_checkout()); print(p.resource('hands', 'sim.toml'))")
    mod_file, checkout, hand_file = r.stdout.split()
    assert mod_file.startswith(str(site)) and checkout == "None" and hand_file.startswith(str(site))
    r = run("softhand", "--version")
    assert re.fullmatch(r"softhand \d+\.\d+\.\d+\S*\n", r.stdout), r.stdout

    up = subprocess.Popen(["softhand", "up", "--sim"], cwd=work, env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while True:
            r = run("softhand", "status", "--check", check=False)
            if r.returncode == 0 or time.monotonic() > deadline or up.poll() is not None:
                break
            time.sleep(0.5)
        assert r.returncode == 0, f"status --check rc {r.returncode}\n{r.stdout}\n{r.stderr}"
        assert "board: link up" in r.stdout, r.stdout
        (tmp_path / "example.py").write_text(readme_example())
        r = run("python", str(tmp_path / "example.py"), timeout=60)
        assert "accepted" in r.stdout and "contact:" in r.stdout, r.stdout
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGINT)
        try:
            out = up.communicate(timeout=30)[0].decode(errors="replace")
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, signal.SIGKILL)
            out = up.communicate()[0].decode(errors="replace")
    assert up.returncode == 0, out[-3000:]
    assert "Traceback" not in out, out[-3000:]

    r = run("softhand", "experiment", "contact-switch", "--sim", "--duration-scale", "0.1", timeout=240)
    data = home / ".local" / "share" / "softhand"
    results = list((data / "results").glob("contact-switch-*/results.json"))
    assert len(results) == 1, (r.stdout[-2000:], sorted(p.name for p in data.rglob("*"))[:40])
    assert (data / "results" / "sim-calibration").is_dir()
    assert not any(work.iterdir()), f"written into the working folder: {list(work.iterdir())}"

    after = _snapshot(site)
    added = sorted(set(after) - set(before))
    changed = sorted(k for k in set(after) & set(before) if after[k] != before[k])
    assert not added and not changed, f"written into site-packages: added {added[:10]}, changed {changed[:10]}"
