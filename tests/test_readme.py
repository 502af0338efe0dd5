"""Every command the README shows, copied as written, in a clean clone of the repository: each exits 0,
and together they leave ``git status --porcelain`` empty (no tracked file changed, nothing untracked
outside the ignored folders).  The long ones (the mlp runs, the ``make`` targets that regenerate the
committed pages) run under ``-m slow``."""

from __future__ import annotations

import hashlib
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: commands too long for the default suite (a minute or more on two cores): ``make test-slow``
LONG = ("backend=mlp", "outputs/demo/mlp", "make reproduce", "make extensions", "make bench")
#: the README commands the default suite's test has run in this module's clone
RAN: set[str] = set()
#: what a README ``make`` target runs here (``make test`` is what runs this file; the set-up is CI's)
MAKE = {"make train": "train.py experiment=quick"}


def blocks(kind: str) -> list[str]:
    """The README's code blocks of ``kind`` ("" for shell commands, "python")."""
    out, current, lang = [], None, None
    for line in README.read_text().splitlines():
        if line.startswith("```") and current is None:
            current, lang = [], line[3:].strip()
        elif line.startswith("```"):
            if lang == kind:
                out.append("\n".join(current) + "\n")
            current = None
        elif current is not None:
            current.append(line)
    return out


def commands() -> list[str]:
    out = []
    for block in blocks(""):
        for line in block.splitlines():
            line = line.split("  #")[0].strip()
            if line and line != "make test":
                out.append(line)
    return out


def test_the_readme_is_a_guide_of_at_most_1200_words_with_its_commands_here():
    assert len(README.read_text().split()) <= 1200
    cmds = commands()
    assert "make train" in cmds and any("deepcq.plot" in c for c in cmds) and any("env.layout=" in c for c in cmds)
    assert any("-m " in c for c in cmds) and blocks("python")


@pytest.fixture(scope="module")
def clone(tmp_path_factory):
    """A clean clone of HEAD, with numba's compiled loops of this checkout (the same sources get the same
    cache keys when the files carry the same times), so the commands do not compile again."""
    d = tmp_path_factory.mktemp("readme") / "deepcq"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(d)], check=True)
    for src in (ROOT / "deepcq").rglob("*.py"):
        dst = d / src.relative_to(ROOT)
        if dst.exists() and dst.read_bytes() == src.read_bytes():
            st = src.stat()
            os.utime(dst, ns=(st.st_atime_ns, st.st_mtime_ns))
    for cache in (ROOT / "deepcq").rglob("__pycache__"):
        shutil.copytree(cache, d / cache.relative_to(ROOT), dirs_exist_ok=True,
                        ignore=shutil.ignore_patterns("*.pyc"))
    # numba keeps a module's cache under <folder name>_<sha1 of the folder's absolute path>: the clone's path
    for sub in (d / "deepcq").glob("**/__pycache__/deps-*/*_" + "[0-9a-f]" * 40):
        folder = os.path.dirname(os.path.abspath(sub.parents[2] / "x.py"))
        sub.rename(sub.with_name(f"{os.path.basename(folder)}_{hashlib.sha1(folder.encode()).hexdigest()}"))
    return d


def run_in(clone: Path, command: str) -> subprocess.CompletedProcess:
    command = MAKE.get(command, command)
    argv = shlex.split(command)
    if argv[0] == ".venv/bin/python":
        argv = [sys.executable, *argv[1:]]
    elif argv[0] == "train.py":
        argv = [sys.executable, *argv]
    elif argv[0] == "make":
        argv = ["make", f"PYTHON={sys.executable}", f"BIN={Path(sys.executable).parent}", f"STAMP={README}", *argv[1:]]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run(argv, cwd=clone, capture_output=True, text=True, timeout=3600, env=env)


def check_clean(clone: Path) -> None:
    status = subprocess.run(["git", "status", "--porcelain"], cwd=clone, capture_output=True, text=True).stdout
    assert status == "", status


def test_the_readme_commands_run_and_change_no_tracked_file(clone):
    for command in [c for c in commands() if not any(w in c for w in LONG)]:
        proc = run_in(clone, command)
        assert proc.returncode == 0, (command, proc.stderr[-3000:])
        RAN.add(command)
        if "train.py -m " in command:  # the sweep: every job kept, one line each, one table at its end
            jobs = int(re.search(r"epsilon=([\d.,]+)", command).group(1).count(",")) + 1
            assert proc.stdout.count("done: ") == jobs and f"sweep: {jobs} jobs, best first" in proc.stdout
            assert '"steps_mean"' not in proc.stdout  # no summary JSON unless verbose=true
    for code in blocks("python"):
        proc = subprocess.run([sys.executable, "-c", code], cwd=clone, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, (code, proc.stderr[-3000:])
    check_clean(clone)
    again = run_in(clone, "make train")  # the same settings again: the finished run is kept, not redone
    assert again.returncode == 0 and "already complete: " in again.stdout, again.stderr[-2000:]


@pytest.mark.slow
def test_the_long_readme_commands_run(clone):
    # in the README's order, with the short commands the test above has not run in this clone (a long
    # command may read what a short one wrote: the curves of outputs/demo/tabular and outputs/demo/mlp)
    for command in [c for c in commands() if c not in RAN]:
        proc = run_in(clone, command)
        assert proc.returncode == 0, (command, proc.stderr[-3000:])
