"""The test session's setup, for the two xdist workers of ``make test`` sharing two cores.

* Ctrl-C as Python handles it in the controller and the workers (the Ctrl-C tests send SIGINT to
  subprocesses, which would inherit an ignored or blocked one).
* One torch (OpenMP) thread per process, workers and the tests' subprocesses alike: torch's default
  of one thread per core makes two busy workers spin against each other, and a small network's step
  then takes many times as long.
* ``cli_error``: train.py's check of its command line, run in the test's own process (a subprocess
  would spend a second starting Python for each bad value; ``tests/test_cli.py`` runs the script
  itself for a few).
* On a fresh clone (no numba cache file yet), ``python -m deepcq.warmup`` compiles every numba loop
  once, in two processes, before the workers start; otherwise each worker would compile the same
  loops at the same time.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

# Python's own Ctrl-C handling, whatever the shell left: a shell's background job starts with SIGINT
# ignored, and every subprocess a test starts would inherit that
if threading.current_thread() is threading.main_thread():
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])

PACKAGE = Path(__file__).resolve().parents[1] / "deepcq"
CONFIGS = PACKAGE.parent / "configs"
#: a hand-made 7 x 9 map of the mapf family (obstacles '#'; the free cells form one component)
HAND_GRID = """
.........
.###.###.
.#.....#.
.#.###.#.
...#.#...
.###.###.
.........
"""


@pytest.fixture
def cli_error(capsys):
    """``cli_error(*overrides)``: the one line train.py prints for a bad command line before it exits
    with status 2 (what ``train.py`` runs first, ``deepcq.runs.cli.precheck_overrides``)."""
    from deepcq.runs.cli import precheck_overrides

    def check(*overrides: str) -> str:
        capsys.readouterr()
        with pytest.raises(SystemExit) as exit_info:
            precheck_overrides(list(overrides), CONFIGS)
        out = capsys.readouterr()
        err = out.err.strip().splitlines()
        assert exit_info.value.code == 2 and len(err) == 1 and not out.out, (exit_info.value.code, out)
        return err[0]

    return check


def pytest_configure(config):
    workers = getattr(config.option, "numprocesses", None) or 0
    is_worker = hasattr(config, "workerinput")
    if is_worker or not isinstance(workers, int) or workers < 2 or any(PACKAGE.rglob("*.nbc")):
        return
    proc = subprocess.run([sys.executable, "-m", "deepcq.warmup"], capture_output=True, text=True)
    if proc.returncode:  # the tests will compile what they need themselves
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        print(f"deepcq.warmup failed ({last}); the workers compile on their own", file=sys.stderr)
