"""What a run tells its user before and while it works: the first line (method, game, backend, budget,
run directory), and the one-off compilation of the numba loops on a fresh install, shown as a phase of
its own with an estimated bar instead of a silent minute at "0/1000"."""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time

#: the loops each kind of run calls first, ``(module, function names)``, and about how long compiling
#: them takes on two laptop cores (``find deepcq -name '*.nb[ci]' -delete && time python -m deepcq.warmup PART``)
COMPILED = {
    "tabular": (("deepcq.tabular.kernels", ("prelearn", "cq_run", "baseline_run")), 45),
    "mlp-cq": (("deepcq.neural.kernels", ("cq_segments",)), 40),
    "mlp-others": (("deepcq.neural.kernels", ("base_segments",)), 30),
}


def warm_part(backend: str, family: str) -> str:
    """The :mod:`deepcq.warmup` part that compiles what a run of ``family`` on ``backend`` calls."""
    if backend == "tabular":
        return "tabular"
    return "mlp-cq" if family == "cq" else "mlp-others"


def is_compiled(part: str) -> bool:
    """Whether numba's on-disk cache holds the loops of ``part`` (a fresh install holds none)."""
    import importlib

    (module, names), _ = COMPILED[part]
    mod = importlib.import_module(module)
    for name in names:
        try:
            if not os.path.exists(getattr(mod, name)._cache._cache_file._index_path):
                return False
        except AttributeError:  # another numba's internals: assume compiled, as the loops will say nothing
            return True
    return True


def compile_once(backend: str, family: str, progress: bool, log=print) -> None:
    """On a fresh install, compile the run's loops first (``python -m deepcq.warmup PART`` in a process
    of its own), with a bar that shows the elapsed time against the usual compile time."""
    part = warm_part(backend, family)
    if os.environ.get(WARMING) or family == "deep" or is_compiled(part):  # deep: torch's networks, no numba loop of note
        return
    import subprocess

    _, estimate = COMPILED[part]
    log(f"compiling the {part} loops with numba: once per install, about {estimate} s")
    with estimated_bar(f"compiling ({part}, once per install)", estimate, progress):
        # in a process of its own: the warm-up composes configs (Hydra's global state) and its tiny runs
        # must not compile again; a failure only means the run compiles as it goes
        subprocess.run([sys.executable, "-m", "deepcq.warmup", part], env={**os.environ, WARMING: "1"},
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


WARMING = "DEEPCQ_WARMING"  # set in the warm-up's process: its own tiny runs do not start another


@contextlib.contextmanager
def estimated_bar(desc: str, estimate_s: float, show: bool = True):
    """A bar over the seconds a phase usually takes (it stops at 99 % if the phase takes longer, and
    completes when it ends): a wait whose length cannot be measured as it goes, still shown with an ETA."""
    if not show:
        yield
        return
    from tqdm import tqdm

    total = max(1, int(estimate_s))
    bar = tqdm(total=total, desc=desc, unit="s", bar_format="{desc}: {percentage:3.0f}%|{bar}| {n}/{total} s "
               "[{elapsed}<{remaining}, estimated]")
    with _ticking(bar, lambda t: setattr(bar, "n", min(total - 1, int(t)))):
        yield
    bar.n = total
    bar.close()


@contextlib.contextmanager
def elapsed(desc: str, show: bool = True):
    """A line that counts the seconds of a phase with no measure of its own progress (one compiled call:
    the mlp backend's DQN prelearning); it goes when the phase ends."""
    if not show:
        yield
        return
    from tqdm import tqdm

    bar = tqdm(total=None, desc=desc, bar_format="{desc}: {elapsed}", leave=False)
    with _ticking(bar, lambda t: None):
        yield
    bar.close()


@contextlib.contextmanager
def _ticking(bar, tick):
    """Redraw ``bar`` twice a second from a helper thread while the block runs (``tick(seconds)`` first)."""
    stop = threading.Event()
    t0 = time.monotonic()

    def loop():
        while not stop.wait(0.5):
            tick(time.monotonic() - t0)
            bar.refresh()

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
        if sys.exc_info()[0] is not None:
            bar.close()


def first_line(cfg: dict, method, backend: str, game, params, run_dir, episodes: int, settings=None) -> str:
    """``gpcq on tunnel_to_goal (2 agents), backend tabular: 3 trials x 1000 episodes (cap 10000 steps),
    prelearning 3000 episodes per agent -> DIR``, with a hint where the budget is the thesis's whole protocol."""
    trials = cfg["trials"]
    line = (f"{method.name} on {game.name} ({game.n_agents} agents), backend {backend}: {trials} trial"
            f"{'s' if trials != 1 else ''} x {episodes} episodes (cap {cfg['max_steps']} steps)")
    if method.prelearns:
        line += f", prelearning {params.prelearn.episodes} episodes per agent"
        if params.prelearn.stop == "auto":
            line += " at most"
    if method.family == "deep" and settings is not None:
        frames = settings.deep.frames
        if frames == "cq":
            line += (", frames: as many as tabular gpcq spends on this game (fair budget: its prelearning and "
                     "multi-agent joint steps), counted per trial over its copies of the game; a trial runs until "
                     f"both its frames are spent and {episodes} episodes have finished")
        elif frames is not None:
            line += (f", {frames} frames per trial (joint steps over its copies of the game); a trial runs until "
                     f"both are spent and {episodes} episodes have finished")
    line += f" -> {run_dir}"
    if (cfg.get("experiment") or {}).get("name") == "thesis" and trials >= 50:
        line += "\n  (the thesis's full protocol; experiment=quick runs a small budget, trials=N fewer trials)"
    return line
