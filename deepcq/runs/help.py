"""``python train.py --help``: the config groups and every key of a run, with its type, default and one
line of meaning, generated from the settings dataclasses (the schema's source,
:mod:`deepcq.runs.schema`) and the comment after each field, so a key cannot be missing or described
twice.  A field's meaning is its trailing ``# comment`` (or the comment lines right above it), read
from the class's source with :mod:`tokenize` and :mod:`ast`; a field without one has no meaning, which
``tests/test_help.py`` refuses.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import io
import sys
import textwrap
import tokenize
from pathlib import Path

import yaml

#: what each reward of :data:`deepcq.envs.game.DEFAULT_REWARDS` is paid for (docs/behaviour.md 2)
REWARD_MEANINGS = {"move": "a move into a free cell", "wall": "a bump into a wall (the agent stays)",
                   "collision": "a collision with another agent or the pursuit target (the agent stays)",
                   "goal": "the step that ends the episode (every agent on its goal or touching the target)"}
CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def choices() -> dict[str, tuple]:
    """The allowed values of the keys that take one of a few (the constants the settings' checks use)."""
    from deepcq.neural import config as nc
    from deepcq.params import DETECTORS, ESCAPES, PARTNERS, PRELEARN_STOPS, SAVE_TABLES

    return {"save_tables": SAVE_TABLES, "partner": PARTNERS, "escape": ESCAPES, "detector": DETECTORS,
            "prelearn.stop": PRELEARN_STOPS, "backend.features": nc.FEATURES, "backend.activation": nc.ACTIVATIONS,
            "backend.loss": nc.LOSSES, "backend.target_update": nc.TARGET_UPDATES, "backend.aug_offset": nc.OFFSETS,
            "backend.device": nc.DEVICES, "backend.prelearn_mode": nc.PRELEARN_MODES,
            "backend.prelearn_engine": nc.PRELEARN_ENGINES, "backend.engine": nc.ENGINES, "backend.deep.activation": nc.ACTIVATIONS,
            "backend.deep.target_update": nc.TARGET_UPDATES, "backend.deep.loss": nc.DEEP_LOSSES}
WIDTH = 100


def field_meanings(cls: type) -> dict[str, str]:
    """``{field: meaning}`` of the dataclass ``cls``: the comment after each field's definition, else the
    block of comment lines right above it ('' where there is neither)."""
    source = textwrap.dedent(inspect.getsource(cls))
    lines = source.splitlines()
    comments = {tok.start[0]: tok.string.lstrip("#").lstrip(":").strip()
                for tok in tokenize.generate_tokens(io.StringIO(source).readline) if tok.type == tokenize.COMMENT}
    node = next(n for n in ast.parse(source).body if isinstance(n, ast.ClassDef))
    out = {}
    for item in node.body:
        if not (isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name)):
            continue
        trailing = [comments[n] for n in range(item.lineno, item.end_lineno + 1) if n in comments]
        above, n = [], item.lineno - 1
        while n >= 1 and n in comments and lines[n - 1].lstrip().startswith("#"):
            above.insert(0, comments[n])
            n -= 1
        out[item.target.id] = " ".join(trailing or above).strip()
    return out


def shown(value) -> str:
    """A default as it is typed on the command line (YAML)."""
    if isinstance(value, tuple):
        value = list(value)
    text = yaml.safe_dump(value, default_flow_style=True).strip()
    return text.removesuffix("\n...").removesuffix("...").strip()


def _default(f: dataclasses.Field):
    return f.default_factory() if f.default is dataclasses.MISSING else f.default


def keys_of(cls: type, prefix: str = "", skip: tuple = ()) -> list[tuple[str, str, str, str]]:
    """``(key, type, default, meaning)`` of every field of ``cls`` (a dataclass field of a dataclass type
    is a group of its own, left out here)."""
    meanings = field_meanings(cls)
    overridden = getattr(cls, "SHOWN_DEFAULTS", {})
    rows = []
    for f in dataclasses.fields(cls):
        value = _default(f)
        if f.name in skip or dataclasses.is_dataclass(value):
            continue
        tp = "list of int" if str(f.type) == "tuple" else str(f.type)
        rows.append((prefix + f.name, tp, overridden.get(f.name, shown(value)), meanings.get(f.name, "")))
    return rows


def sections() -> list[tuple[str, list[tuple[str, str, str, str]]]]:
    """The help's key sections, in the order a run config has them."""
    from deepcq.backends import BACKENDS
    from deepcq.envs.game import DEFAULT_REWARDS
    from deepcq.params import Params, Prelearn, RunSettings

    out = [("run settings (deepcq.params.RunSettings)", keys_of(RunSettings)),
           ("learning, the multi-agent phase (deepcq.params.Params)", keys_of(Params)),
           ("prelearn.*: the single-agent phase (deepcq.params.Prelearn; its window follows window)",
            keys_of(Prelearn, "prelearn.", skip=("window",))),
           ("rewards.* (deepcq.envs.game.DEFAULT_REWARDS)",
            [(f"rewards.{k}", "float", shown(v), REWARD_MEANINGS.get(k, "")) for k, v in DEFAULT_REWARDS.items()])]
    for name, backend in BACKENDS.items():
        group = backend.group
        if group is None:
            continue
        out.append((f"backend.*, with backend={name} ({group.__module__}.{group.__name__})", keys_of(group, "backend.")))
        for f in dataclasses.fields(group):
            sub = _default(f)
            if dataclasses.is_dataclass(sub):
                out.append((f"backend.{f.name}.*, with backend={name} ({type(sub).__module__}.{type(sub).__name__}: "
                            f"{field_meanings(group).get(f.name, '')})", keys_of(type(sub), f"backend.{f.name}.")))
    return out


def groups(config_dir: Path = CONFIGS) -> list[tuple[str, list[str], str]]:
    """``(group, options, default)`` of the config groups of ``configs/config.yaml``'s defaults list, the
    options from ``configs/<group>/*.yaml`` (the schema entries, ``*_schema``, are not options)."""
    from deepcq.runs.schema import SCHEMA_SUFFIX

    defaults = yaml.safe_load((config_dir / "config.yaml").read_text())["defaults"]
    out = []
    for entry in defaults:
        if not isinstance(entry, dict):
            continue
        (group, default), = entry.items()
        if group.startswith("override ") or not (config_dir / group).is_dir():
            continue
        options = sorted(p.stem for p in (config_dir / group).glob("*.yaml") if not p.stem.endswith(SCHEMA_SUFFIX))
        out.append((group, options, str(default)))
    return out


def _first_comment(path: Path) -> str:
    for line in path.read_text().splitlines():
        text = line.lstrip("#").strip()
        if line.startswith("#") and text and not text.startswith("@package"):
            return text
    return ""


def _wrap(text: str, indent: int) -> list[str]:
    return textwrap.wrap(text, WIDTH, initial_indent=" " * indent, subsequent_indent=" " * indent) or [""]


def help_text(config_dir: Path = CONFIGS) -> str:
    lines = ["usage: python train.py [GROUP=OPTION ...] [KEY=VALUE ...]",
             "       python train.py -m KEY=A,B ...   (a sweep: one run per combination)", ""]
    lines += _wrap("One training run: trials of a method on a game, written to a run directory (config.yaml, "
                   "trials/, episodes.csv, summary.json; hydra.run.dir in configs/config.yaml names it, and the run "
                   "prints it). Takes about 20 seconds with the defaults (the tabular backend, gpcq on "
                   "tunnel_to_goal, experiment=thesis: 50 trials of 10,000 episodes after 10,000 prelearning "
                   "episodes; 18 s measured on the 2-core build machine, numba's cache filled); backend=mlp "
                   "runs about 150-400 times fewer agent-steps per second (docs/performance.md).", 0)
    lines += ["", "config groups (GROUP=OPTION; default in brackets):"]
    for group, options, default in groups(config_dir):
        lines += _wrap(f"{group}: {', '.join(options)} [{default}]", 2)
        if group == "experiment":
            for opt in options:
                lines += _wrap(f"{opt}: {_first_comment(config_dir / group / f'{opt}.yaml')}", 6)
    lines += _wrap("env.* and method.* come from the option's file (python train.py env=isr --cfg job prints the "
                   "composed config); an experiment sets trials, episodes and prelearn.episodes after the defaults "
                   "below.", 2)
    allowed = choices()
    for title, rows in sections():
        lines += ["", f"{title}:"]
        for key, tp, default, meaning in rows:
            lines.append(f"  {key} ({tp}, default {default}" + (f"; one of {', '.join(allowed[key])}" if key in allowed
                                                                 else "") + ")")
            lines += _wrap(meaning, 6)
    lines += ["", "Hydra's own flags: --cfg job (print the composed config), --hydra-help, -m/--multirun."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None, config_dir: Path = CONFIGS) -> int:
    """Print the help; exit status 0."""
    sys.stdout.write(help_text(config_dir))
    return 0


if __name__ == "__main__":
    sys.exit(main())
