"""logger=csv|tensorboard|wandb: every episode's scalars, readable back, one logger run per trial."""

from __future__ import annotations

import json
import struct
import time
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from deepcq.runs import run as runmod

ROOT = Path(__file__).resolve().parents[1]
TINY = ("method=gpcq", "env=isr", "experiment=quick", "trials=2", "episodes=30", "prelearn.episodes=200",
        "progress=false")


def config(*overrides: str) -> dict:
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        return OmegaConf.to_container(compose(config_name="config", overrides=list(overrides)), resolve=True)


def logged_run(tmp_path: Path, logger: str) -> tuple[Path, list[dict]]:
    d = tmp_path / "run"
    runmod.run(config(*TINY, f"logger={logger}", f"cache_dir={tmp_path / 'c'}"), d, log=lambda *_: None)
    return d, [runmod.load_records(d, i) for i in range(2)]


def test_csv_logger_writes_every_episode_of_every_trial(tmp_path):
    d, recs = logged_run(tmp_path, "csv")
    for i, rec in enumerate(recs):
        scalars = d / "logs" / "csv" / f"trial_{i:03d}" / "scalars"
        rows = [ln.split(",") for ln in (scalars / "episode" / "steps.csv").read_text().split()]
        assert [int(float(v)) for _, v in rows] == rec["steps"].tolist()
        assert (scalars / "episode" / "return_agent_2.csv").exists()
        assert (scalars / "trial" / "agent_steps_per_s.csv").exists()


def test_tensorboard_event_files_read_back(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    d, recs = logged_run(tmp_path, "tensorboard")
    for i, rec in enumerate(recs):
        acc = EventAccumulator(str(d / "logs" / "tensorboard" / f"trial_{i:03d}"))
        acc.Reload()
        steps = [e.value for e in acc.Scalars("episode/steps")]
        assert steps == rec["steps"].tolist()
        assert [e.step for e in acc.Scalars("episode/augmented_agent_1")] == list(range(30))
        assert "_hparams_/experiment" in acc.summary_metadata  # the hyper-parameters in the trial's own run
        assert not [p for p in (d / "logs" / "tensorboard" / f"trial_{i:03d}").iterdir() if p.is_dir()]  # no sub-run


def wandb_history(path: Path, key: str) -> list:
    """``key``'s logged values from an offline W&B run file (LevelDB-style log of protobuf records,
    after a 7-byte ``:W&B`` header; 32 KiB blocks; record types 1 full, 2 first, 3 middle, 4 last)."""
    from wandb.proto import wandb_internal_pb2

    data, pos, records, part = path.read_bytes(), 7, [], b""
    while pos + 7 <= len(data):
        left = 32768 - pos % 32768
        _, length, kind = struct.unpack("<IHB", data[pos:pos + 7]) if left >= 7 else (0, 0, 0)
        if left < 7 or (kind == 0 and length == 0):
            pos += left
            continue
        chunk, pos = data[pos + 7:pos + 7 + length], pos + 7 + length
        part = chunk if kind in (1, 2) else part + chunk
        if kind in (1, 4):
            records.append(part)
    values = []
    for raw in records:
        rec = wandb_internal_pb2.Record()
        rec.ParseFromString(raw)
        if rec.WhichOneof("record_type") == "history":
            items = {i.key or "/".join(i.nested_key): i.value_json for i in rec.history.item}
            if key in items:
                values.append(json.loads(items[key]))
    return values


def test_wandb_offline_run_files(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    d, recs = logged_run(tmp_path, "wandb")
    runs = sorted((d / "logs" / "wandb").glob("offline-run-*"))
    assert len(runs) == 2
    want = sorted(rec["steps"].tolist() for rec in recs)
    # W&B's service process writes the run files; on a loaded machine it can still be writing when
    # finish() has returned (CI once read one run's history empty), so read until it is all there
    for _ in range(40):
        logged = sorted(wandb_history(next(r.glob("run-*.wandb")), "episode/steps") for r in runs)
        if logged == want:
            break
        time.sleep(0.5)
    assert logged == want


def test_a_logger_without_its_package_or_unknown_is_one_line(tmp_path):
    import importlib.util

    cases = [("logger.name=mlflow", "unknown logger 'mlflow'; allowed: none, csv, tensorboard, wandb")]
    for kind in ("tensorboard", "wandb"):
        if importlib.util.find_spec(kind) is None:
            cases.append((f"logger={kind}", f'needs the {kind} package, which is not installed: pip install "deepcq[logging]"'))
    for override, expected in cases:
        proc = subprocess.run([sys.executable, "train.py", f"hydra.run.dir={tmp_path / 'r'}", *TINY, override],
                              cwd=ROOT, capture_output=True, text=True, timeout=120)
        err = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(err) == 1 and expected in err[0], proc.stderr


def test_the_logger_is_not_a_result_setting(tmp_path):
    """Switching the logger on for a resumed run is allowed (it does not change what is learned)."""
    cfg = config(*TINY, f"cache_dir={tmp_path / 'c'}")
    runmod.run(cfg, tmp_path / "run", log=lambda *_: None)
    resumed = runmod.run(dict(cfg, resume=True, logger={"name": "csv"}), tmp_path / "run", log=lambda *_: None)
    assert resumed["complete"]
