"""Mid-trial checkpoints (docs/reliability.md, "Mid-trial checkpoints"): a run interrupted in the middle
of a trial (Ctrl-C at a boundary, SIGINT or SIGKILL of ``train.py``) and resumed with ``resume=true``
writes the records and tables of an uninterrupted run, bit for bit."""

from __future__ import annotations

import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from deepcq import checkpoint as ckpt
from deepcq.runs import run as runmod

ROOT = Path(__file__).resolve().parents[1]
TAB = ("env=tunnel_to_goal", "experiment=quick", "prelearn.episodes=200", "max_steps=300", "progress=false")
MLP = ("backend=mlp", "env=tunnel_to_goal", "experiment=quick", "prelearn.episodes=60", "max_steps=60",
       "backend.hidden=[16]", "backend.batch_size=16", "backend.buffer_size=256", "progress=false")
DEEP = ("backend=mlp", "env=tunnel_to_goal", "experiment=quick", "max_steps=60", "backend.deep.envs=4",
        "backend.deep.hidden=[16]", "backend.deep.batch_size=16", "backend.deep.steps_per_batch=4",
        "backend.deep.updates_per_batch=1", "backend.deep.mixer_embed_dim=4", "backend.deep.frames=null",
        "progress=false")
quiet = lambda *_: None  # noqa: E731


def config(*overrides: str) -> dict:
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        cfg = compose(config_name="config", overrides=list(overrides))
    return OmegaConf.to_container(cfg, resolve=True)


def trial_files(run_dir: Path) -> dict[str, dict]:
    """Every trial file's arrays (npz: records and tables; mlp .pt: tables), without the wall time."""
    import torch

    out = {}
    for path in sorted((run_dir / "trials").glob("trial_*")):
        if path.suffix == ".npz":
            with np.load(path) as z:
                out[path.name] = {k: z[k] for k in z.files if k != "wall_s"}
        else:
            out[path.name] = torch.load(path, weights_only=True)
    return out


def assert_same(a, b, where: str = "") -> None:
    import torch

    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            assert_same(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), where
    else:
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), where


def interrupt_at_boundary(monkeypatch, at: int) -> list[int]:
    """A Ctrl-C held back until the ``at``-th boundary (as :meth:`Slot.atomic` holds one); returns the
    count of boundaries seen."""
    seen = [0]
    original = ckpt.Slot.boundary

    def boundary(self, capture, reached, of):
        seen[0] += 1
        if seen[0] == at:
            self.store.interrupted = True
        return original(self, capture, reached, of)

    monkeypatch.setattr(ckpt.Slot, "boundary", boundary)
    return seen


def assert_resumes_mid_batch(cfg: dict, tmp_path: Path, monkeypatch, at: int = 25) -> None:
    """``cfg`` run whole, and again stopped at boundary ``at`` (a checkpoint saved) then resumed: the
    resumed run says so and its trial files are the whole run's, bit for bit."""
    full = tmp_path / "full"
    runmod.run(dict(cfg, checkpoint_every=None), full, log=quiet)
    cut = tmp_path / "cut"
    with monkeypatch.context() as m:
        seen = interrupt_at_boundary(m, at)
        with pytest.raises(SystemExit):
            runmod.run(dict(cfg, checkpoint_every=3600.0), cut, log=quiet)
        assert seen[0] == at
    assert list((cut / "checkpoints").glob("*.pt"))
    resumed = []
    assert runmod.run(dict(cfg, resume=True, checkpoint_every=3600.0), cut, log=resumed.append)["complete"]
    assert any(line.startswith("resuming from ") for line in resumed), resumed
    assert_same(trial_files(cut), trial_files(full))


CASES = {
    "tabular-gpcq": (*TAB, "method=gpcq", "trials=2", "episodes=1300"),
    "tabular-independent": (*TAB, "method=independent", "trials=1", "episodes=1300"),
    "tabular-gpcqwu-probe": (*TAB, "method=gpcqwu", "trials=1", "episodes=1300", "escape=probe", "escape_after=100",
                             "escape_probe=100", "escape_window=50"),
    "mlp-gpcq": (*MLP, "method=gpcq", "trials=2", "episodes=8"),
    "mlp-independent": (*MLP, "method=independent", "trials=2", "episodes=10"),
    "mlp-qmix": (*DEEP, "method=qmix", "trials=2", "episodes=8"),
}
#: the boundary the Ctrl-C comes at: mid-trial (tabular chunks are 500 episodes; mlp rounds are steps)
AT = {"tabular-gpcq": 3, "tabular-independent": 2, "tabular-gpcqwu-probe": 4, "mlp-gpcq": 25, "mlp-independent": 30,
      "mlp-qmix": 12}


@pytest.mark.parametrize("case", list(CASES))
def test_a_run_interrupted_mid_trial_resumes_to_the_uninterrupted_files(tmp_path, monkeypatch, case):
    cfg = config(*CASES[case], f"cache_dir={tmp_path / 'cache'}")
    full = tmp_path / "full"
    runmod.run(dict(cfg, checkpoint_every=None), full, log=quiet)
    cut = tmp_path / "cut"
    lines = []
    with monkeypatch.context() as m:
        seen = interrupt_at_boundary(m, AT[case])
        with pytest.raises(SystemExit):
            runmod.run(dict(cfg, checkpoint_every=3600.0), cut, log=lines.append)
        assert seen[0] == AT[case]
    saved = list((cut / "checkpoints").glob("*.pt"))
    assert saved, lines
    note = next(line for line in lines if line.startswith("interrupted:"))
    assert "checkpointed at episode" in note, note
    resumed = []
    summary = runmod.run(dict(cfg, resume=True, checkpoint_every=3600.0), cut, log=resumed.append)
    assert summary["complete"]
    assert not any(" is damaged (" in line for line in resumed), resumed
    assert any(line.startswith("resuming from ") and " at episode " in line for line in resumed), resumed
    assert_same(trial_files(cut), trial_files(full))
    assert not list((cut / "checkpoints").glob("*.pt"))  # finished trials retire their checkpoints


def test_checkpoints_at_every_boundary_change_no_result(tmp_path):
    """``checkpoint_every=0`` (a save and live records at every boundary) writes what a run without
    checkpoints writes; the live records are those of the finished trial cut to the episodes done."""
    cfg = config(*CASES["tabular-gpcq"], "trials=1", f"cache_dir={tmp_path / 'cache'}")
    runmod.run(dict(cfg, checkpoint_every=None), tmp_path / "off", log=quiet)
    live = []
    original = ckpt.Checkpoints.__init__

    def init(self, *a, **kw):
        original(self, *a, **kw)
        self.on_records = lambda trial, rec: live.append((trial, rec))

    ckpt.Checkpoints.__init__ = init
    try:
        ckpt.RECORDS_EVERY_S, every = 0.0, ckpt.RECORDS_EVERY_S
        runmod.run(dict(cfg, checkpoint_every=0), tmp_path / "every", log=quiet)
    finally:
        ckpt.Checkpoints.__init__ = original
        ckpt.RECORDS_EVERY_S = every
    assert_same(trial_files(tmp_path / "every"), trial_files(tmp_path / "off"))
    final = runmod.load_records(tmp_path / "every", 0)
    assert [len(r["steps"]) for _, r in live] == [500, 1000]
    for trial, rec in live:
        assert trial == 0 and set(rec) == {"steps", "truncated", "collisions", "returns", "augmented"}
        for k, v in rec.items():
            assert np.array_equal(v, final[k][: len(v)])


def test_a_damaged_or_foreign_checkpoint_is_ignored_in_one_line(tmp_path, monkeypatch):
    cfg = config(*CASES["tabular-independent"], f"cache_dir={tmp_path / 'cache'}")
    runmod.run(dict(cfg, checkpoint_every=None), tmp_path / "full", log=quiet)
    cut = tmp_path / "cut"
    with monkeypatch.context() as m:
        interrupt_at_boundary(m, 1)
        with pytest.raises(SystemExit):
            runmod.run(cfg, cut, log=quiet)
    [path] = (cut / "checkpoints").glob("*.pt")
    path.write_bytes(path.read_bytes()[:100])
    lines = []
    runmod.run(dict(cfg, resume=True), cut, log=lines.append)
    [note] = [line for line in lines if " is damaged (" in line]
    assert note.startswith(f"{path} is damaged (") and note.endswith("; its trials restart")
    assert_same(trial_files(cut), trial_files(tmp_path / "full"))
    # a checkpoint of other seeds under the trial's key is not used
    store = ckpt.Checkpoints(tmp_path / "x", 0, log=lines.append)
    store.save("trial_000", {"q": 1}, {"trials": [0], "seeds": [5]}, {0: (1, 2)})
    assert store.load("trial_000", {"trials": [0], "seeds": [6]}) is None
    assert lines[-1].endswith("holds other trials (trials [0], seeds [5], not trials [0], seeds [6]); not used")


def test_checkpoint_every_is_checked_in_one_line():
    with pytest.raises(runmod.ConfigError, match=r"^checkpoint_every must be a number >= 0, got -1.0$"):
        runmod.check_config(config(*TAB, "method=gpcq", "checkpoint_every=-1"))


KILLED = {  # a long tabular trial, a batch of two mlp trials, a batch of two qmix trials
    "tabular-gpcq": ("method=gpcq", "env=cit", "trials=1", "episodes=40000", "prelearn.episodes=300"),
    "mlp-gpcq": ("method=gpcq", "backend=mlp", "env=tunnel_to_goal", "trials=2", "episodes=150",
                 "prelearn.episodes=200", "max_steps=200"),
    "mlp-qmix": ("method=qmix", "backend=mlp", "env=tunnel_to_goal", "trials=2", "episodes=40", "max_steps=200",
                 "backend.deep.frames=null", "backend.deep.envs=4"),
}


def test_train_py_killed_mid_trial_resumes_to_the_uninterrupted_records(tmp_path):
    """SIGINT and SIGKILL of ``train.py`` at seeded random moments after its first checkpoint; each restart
    resumes the interrupted trial from its checkpoint, and the finished files are the uninterrupted run's."""
    killed_and_resumed(tmp_path, KILLED["tabular-gpcq"])


@pytest.mark.slow
@pytest.mark.parametrize("case", ["mlp-gpcq", "mlp-qmix"])
def test_train_py_killed_mid_batch_resumes_to_the_uninterrupted_records(tmp_path, case):
    """The same for the mlp backend's batched trials (the CQ family and the deep family)."""
    killed_and_resumed(tmp_path, KILLED[case])


def killed_and_resumed(tmp_path, case: tuple) -> None:
    args = (*case, "experiment=quick", "checkpoint_every=0", "progress=false", "resume=true",
            f"cache_dir={tmp_path / 'c'}")
    full = tmp_path / "full"
    proc = subprocess.run([sys.executable, "train.py", f"hydra.run.dir={full}", *args, "checkpoint_every=null"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    cut = tmp_path / "cut"
    rng = random.Random(7)
    reached = []
    for sig in (signal.SIGINT, signal.SIGKILL):
        p = subprocess.Popen([sys.executable, "train.py", f"hydra.run.dir={cut}", *args], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        end = time.monotonic() + 120
        while not list((cut / "checkpoints").glob("*.pt")) and p.poll() is None:
            assert time.monotonic() < end, "no checkpoint"
            time.sleep(0.02)
        time.sleep(rng.uniform(0.0, 0.1))
        assert p.poll() is None, "the run ended before it could be interrupted"
        p.send_signal(sig)
        out, err = p.communicate(timeout=120)
        assert "Traceback" not in err, err[-2000:]
        reached += [line for line in (out + err).splitlines() if "checkpointed at episode" in line]
    assert reached  # the SIGINT's line says how far the checkpoint got
    proc = subprocess.run([sys.executable, "train.py", f"hydra.run.dir={cut}", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert_same(trial_files(cut), trial_files(full))
