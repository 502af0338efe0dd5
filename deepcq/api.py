"""The Python API (docs/api.md): train a run, load its records, act with its learned policy.

* :func:`train` composes the config as ``python train.py`` does (configs/config.yaml through Hydra's
  compose API, the same checks, the same run directory) and runs it.
* :func:`load_run` reads a run directory into a :class:`Run`.
* :func:`load_policy` rebuilds a trial's greedy policy as a :class:`Policy` that acts on the
  PettingZoo env's observations (``actions = policy(observations)``).
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from deepcq.runs.rundir import ConfigError

#: the config groups (a string picks the option; a mapping's ``name`` does, its other keys are settings)
GROUPS = ("method", "env", "backend", "experiment", "logger")
_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")


def config_dir() -> Path:
    """The ``configs/`` directory next to the package (the repository root)."""
    import deepcq

    path = Path(deepcq.__file__).resolve().parents[1] / "configs"
    if not (path / "config.yaml").is_file():
        raise ConfigError(f"no configs/config.yaml next to the deepcq package (looked in {path}); deepcq.train "
                          "needs the repository's configs/: install it editable (pip install -e .) from a clone")
    return path


# -- Python values as Hydra override strings ---------------------------------------------------


def _plain(value):
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _text(key: str, value) -> str:
    """``value`` in Hydra's override grammar; strings are quoted when bare text would read otherwise."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        value = value.replace("${", "\\${")  # a literal, not an OmegaConf interpolation
        return value if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_./-]*", value) else "'" + value.replace("'", "\\'") + "'"
    if isinstance(value, list):
        return "[" + ",".join(_text(key, v) for v in value) + "]"
    raise ConfigError(f"{key}={value!r}: a setting's value must be a number, string, bool, None or a list of them "
                      f"(a mapping sets the keys under {key})")


def _same(a, b) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def _override(key: str, value) -> str:
    """``key=value`` as Hydra reads it, checked by reading it back."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    if not isinstance(key, str) or not _KEY.fullmatch(key):
        raise ConfigError(f"bad setting name {key!r}; allowed: dotted names such as epsilon or backend.lr")
    if key == "hydra" or key.startswith("hydra."):
        raise ConfigError(f"{key} is Hydra's own setting; give the run directory as run_dir=")
    value = _plain(value)
    text = f"{key}={_text(key, value)}"
    want = value.replace("${", "\\${") if isinstance(value, str) else value
    try:
        got = OverridesParser.create().parse_override(text).value()
    except Exception:  # noqa: BLE001 - any parse failure is one line
        got = object()
    if not _same(want, _plain(got)):
        raise ConfigError(f"cannot pass {key}={value!r} to the config (Hydra would not read it back as given)")
    return text


def _flat(prefix: str, mapping: Mapping) -> list[tuple[str, object]]:
    out = []
    for k, v in mapping.items():
        key = f"{prefix}.{k}"
        out.extend(_flat(key, v) if isinstance(v, Mapping) else [(key, v)])
    return out


def overrides(**settings) -> list[str]:
    """Hydra override strings of Python ``settings``: ``epsilon=0.2`` -> ``epsilon=0.2``; a mapping sets
    the keys under its name (``prelearn={"episodes": 200}`` -> ``prelearn.episodes=200``); for a config
    group (:data:`GROUPS`) a string picks the option and a mapping's ``name`` does
    (``backend={"name": "mlp", "lr": 1e-3}`` -> ``backend=mlp``, ``backend.lr=0.001``); None leaves a
    group at its default."""
    out = []
    for key, value in settings.items():
        if key in GROUPS and value is None:
            continue
        if isinstance(value, Mapping):
            value = dict(value)
            if key in GROUPS and "name" in value:
                out.append(_override(key, value.pop("name")))
            out.extend(_override(k, v) for k, v in _flat(key, value))
        else:
            out.append(_override(key, value))
    return out


# -- training ----------------------------------------------------------------------------------


def compose(overrides: list[str]):
    """The full config (Hydra's node included) of ``overrides``, checked as the CLI checks it; a
    one-line :class:`ConfigError` otherwise.  Returns ``(full, plain)``: ``plain`` is the resolved run
    config the runner takes."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf import open_dict, read_write
    from omegaconf.errors import OmegaConfBaseException

    from deepcq.runs.cli import check_composed, one_line_error

    where = str(config_dir())
    try:
        with initialize_config_dir(version_base="1.3", config_dir=where):
            full = hydra_compose(config_name="config", overrides=overrides, return_hydra_config=True)
        task = copy.deepcopy(full)
        with read_write(task), open_dict(task):
            del task["hydra"]
        plain = check_composed(task, overrides)
        str(full.hydra.run.dir)  # resolved now: a bad value fails here, in one line
    except ConfigError:
        raise
    except (HydraException, OmegaConfBaseException, ValueError) as exc:
        raise ConfigError(one_line_error(exc, where, overrides)) from None
    return full, plain


def _write_hydra_files(full, run_dir: Path) -> None:
    """What Hydra writes for a CLI run (``.hydra/config.yaml``, ``hydra.yaml``, ``overrides.yaml``)."""
    from omegaconf import OmegaConf, open_dict, read_write

    from deepcq import io as dio

    full = copy.deepcopy(full)
    with read_write(full), open_dict(full):
        full.hydra.run.dir = str(run_dir)
        full.hydra.runtime.output_dir = str(run_dir)
        full.hydra.job.name = "train"
    task = copy.deepcopy(full)
    with read_write(task), open_dict(task):
        del task["hydra"]
    out = run_dir / str(full.hydra.output_subdir or ".hydra")
    dio.write_text(out / "config.yaml", OmegaConf.to_yaml(task))
    dio.write_text(out / "hydra.yaml", OmegaConf.to_yaml(OmegaConf.create({"hydra": full.hydra})))
    dio.write_text(out / "overrides.yaml", OmegaConf.to_yaml(full.hydra.overrides.task))


def train(method: str | Mapping = "gpcq", env: str | Mapping = "tunnel_to_goal", backend: str | Mapping = "tabular",
          experiment: str | Mapping | None = None, run_dir: str | Path | None = None, **settings) -> "Run":
    """Train ``method`` on ``env`` with ``backend`` as ``python train.py`` would, and return the :class:`Run`.

    ``experiment`` None is the config's default (``thesis``: the thesis's 50 trials); ``quick`` is a
    smoke budget.  ``settings`` are any other config keys as Python values (:func:`overrides`), e.g.
    ``epsilon=0.2``, ``prelearn={"episodes": 200}`` or ``**{"backend.lr": 1e-3}``.  The run goes to
    ``run_dir``, else to the directory the CLI would use (the config's ``hydra.run.dir``, relative to
    the current directory).  Bad settings raise a one-line :class:`ConfigError` before anything is
    written; Ctrl-C keeps the finished trials (``resume=True`` continues) and raises KeyboardInterrupt."""
    from deepcq.runs.cli import check_run_dir
    from deepcq.runs.run import run

    given = overrides(method=method, env=env, backend=backend, experiment=experiment, **settings)
    full, plain = compose(given)
    where = Path(run_dir if run_dir is not None else str(full.hydra.run.dir)).absolute()
    check_run_dir(where)
    from deepcq.runs import rundir

    rundir.make_dir(where, "run directory")
    _write_hydra_files(full, where)
    try:
        run(plain, where, launch_dir=Path.cwd())
    except SystemExit as exc:
        if exc.code == 130:
            raise KeyboardInterrupt(f"interrupted; the finished trials are kept in {where}") from None
        raise
    return load_run(where)


# -- reading a run -----------------------------------------------------------------------------


class Run:
    """A run directory: ``config`` (the resolved config), ``summary`` (``{}`` until the run has ended),
    each trial's per-episode ``records`` (steps, truncated, collisions, returns, augmented, wall_s)."""

    def __init__(self, path: Path, config: dict, summary: dict):
        self.path, self.config, self.summary = path, config, summary
        self._records: dict[int, dict] = {}

    def __repr__(self) -> str:
        c = self.config
        return (f"Run({str(self.path)!r}: {c['method']['name']} {c['backend']['name']} on {c['env']['name']}, "
                f"{len(self.trial_ids)} of {c['trials']} trials{'' if self.complete else ', not complete'})")

    @property
    def complete(self) -> bool:
        """Whether the run ended with every trial finished (its summary says so)."""
        return bool(self.summary.get("complete"))

    @property
    def trial_ids(self) -> list[int]:
        """The trials of this run that have finished (a records file), in order."""
        return [i for i in range(int(self.config["trials"]))
                if (self.path / "trials" / f"trial_{i:03d}.npz").is_file()]

    def records(self, trial: int = 0) -> dict:
        """Trial ``trial``'s per-episode records, numpy arrays."""
        from deepcq.runs.run import load_records

        if isinstance(trial, bool) or not isinstance(trial, (int, np.integer)):
            raise ConfigError(f"trial must be an integer, got {trial!r}")
        if trial not in self._records:
            rec = load_records(self.path, int(trial))
            if rec is None:
                have = self.trial_ids
                raise ConfigError(f"trial {trial} of {self.path} has no records; finished trials: "
                                  f"{', '.join(map(str, have)) if have else 'none'}")
            self._records[int(trial)] = rec
        return self._records[int(trial)]

    @property
    def trials(self) -> list[dict]:
        """The records of every finished trial, in trial order."""
        return [self.records(i) for i in self.trial_ids]

    def curve(self, block: int = 100) -> np.ndarray:
        """Mean steps per block of ``block`` episodes, averaged over the finished trials."""
        from deepcq.runs.run import learning_curve

        if isinstance(block, bool) or not isinstance(block, (int, np.integer)) or block < 1:
            raise ConfigError(f"block must be a positive integer, got {block!r}")
        if not self.trial_ids:
            raise ConfigError(f"{self.path} has no finished trial yet")
        return learning_curve(self.trials, int(block))

    def game(self):
        """The game the run learned on, rebuilt from its config (checked against the run's game stamp)."""
        from deepcq.runs import rundir
        from deepcq.runs.run import make_game

        env = self.config["env"]
        try:
            game = make_game(env, self.config["max_steps"], self.config.get("rewards"))
        except ValueError as exc:
            raise ConfigError(f"cannot rebuild the game of {self.path}: {exc}") from None
        rundir.check_game_stamp(self.path, game, what="load")
        return game

    def make_env(self, render_mode: str | None = None):
        """The run's game as a PettingZoo parallel env (deepcq.envs.grid_env.GridParallelEnv, what
        ``deepcq.envs.maze_v0`` / ``pursuit_v0`` make), with the layout's own notation."""
        from deepcq.envs.grid_env import GridParallelEnv
        from deepcq.envs.layout import load_layout

        env = self.config["env"]
        notation = load_layout(env["layout"]).notation if env.get("kind") == "maze" else "cells"
        return GridParallelEnv(self.game(), render_mode=render_mode, notation=notation)

    def policy(self, trial: int = 0) -> "Policy":
        return load_policy(self.path, trial)


def load_run(path: str | Path) -> Run:
    """The run in ``path`` (a directory ``train`` or ``python train.py`` wrote)."""
    import json

    import yaml

    path = Path(path)
    if not (path / "config.yaml").is_file():
        raise ConfigError(f"{path} is not a run directory (no config.yaml)")
    try:
        config = yaml.safe_load((path / "config.yaml").read_text())
        summary = json.loads((path / "summary.json").read_text()) if (path / "summary.json").is_file() else {}
    except (ValueError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: unreadable config.yaml or summary.json ({type(exc).__name__})") from None
    if not isinstance(config, dict) or not {"method", "backend", "env", "trials"} <= set(config):
        raise ConfigError(f"{path}/config.yaml is not a run's config")
    return Run(path, config, summary)


# -- acting --------------------------------------------------------------------------------------


class Policy:
    """A trial's greedy policy on the PettingZoo env's observations: ``actions = policy(observations)``,
    dicts keyed by agent name.

    CQ family: each agent acts greedily on ``Q_aug(s_k, s_l)`` when its pair with another agent's
    current local state is augmented (the first such agent in agent order, as deepcq.evaluate's
    rollout: deterministic where the learner draws among several), else greedily on ``Q_k``
    (docs/behaviour.md 5).  The other agents' states include those that have finished (they stay on
    their goals): the policy remembers each agent's last observation; an observation of every agent
    (what ``reset()`` returns) starts afresh.  ``matched`` tells, after each call, which agents acted
    on an augmented pair ``(partner name, s_l)``."""

    def __init__(self, run: Run, trial: int, game, choose, description: str, nets: dict | None = None):
        self.run, self.trial, self.game, self._choose, self.description = run, trial, game, choose, description
        self.networks = nets or {}
        self.agents = [f"agent_{i + 1}" for i in range(game.n_agents)]
        self._states = np.zeros(game.n_agents, np.int64)
        self._seen = np.zeros(game.n_agents, np.bool_)
        self.matched: dict[str, tuple[str, int] | None] = {}

    def __repr__(self) -> str:
        return f"Policy({self.description}, trial {self.trial} of {str(self.run.path)!r})"

    def env(self, render_mode: str | None = None):
        """The PettingZoo env this policy acts in (:meth:`Run.make_env`)."""
        return self.run.make_env(render_mode)

    def reset(self) -> None:
        self._seen[:] = False

    def __call__(self, observations: Mapping) -> dict[str, int]:
        if not isinstance(observations, Mapping):
            raise ValueError("observations must be a dict of agent name to local state, got "
                             f"{type(observations).__name__}")
        S = self.game.n_states
        index = {name: i for i, name in enumerate(self.agents)}
        if set(observations) >= set(self.agents):
            self._seen[:] = False
        for name, obs in observations.items():
            if name not in index:
                raise ValueError(f"unknown agent {name!r}; allowed: {', '.join(self.agents)}")
            value = obs[()] if isinstance(obs, np.ndarray) and obs.ndim == 0 else obs
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value < S:
                raise ValueError(f"observation of {name} must be a local state in 0..{S - 1}, got {obs!r}")
            self._states[index[name]] = int(value)
            self._seen[index[name]] = True
        if not self._seen.all():
            missing = [self.agents[i] for i in np.flatnonzero(~self._seen)]
            raise ValueError(f"no observation yet of {', '.join(missing)}: start with the observations of every "
                             "agent (what env.reset() returns)")
        actions, partners = self._choose(self._states.copy())
        self.matched = {name: (None if partners[index[name]] < 0 else
                               (self.agents[partners[index[name]]], int(self._states[partners[index[name]]])))
                        for name in observations}
        return {name: int(actions[index[name]]) for name in observations}


def _greedy(values: np.ndarray, tolerance: float = 0.0) -> int:
    """The lowest action among the best (within ``tolerance`` of the maximum: the mlp backend's tie rule)."""
    values = np.asarray(values)
    if tolerance > 0:
        return int(np.flatnonzero(values >= values.max() - tolerance)[0])
    return int(np.argmax(values))


def _cq_chooser(q: np.ndarray, pairs: np.ndarray, aug_q: np.ndarray, tolerance: float = 0.0):
    from deepcq.viewers.evaluate import greedy_action

    aug_index = {(int(a), int(sk), int(sl)): row for row, (a, sk, sl, *_) in enumerate(pairs)}

    def choose(s):
        acts, partners = [], []
        for k in range(len(s)):
            a, _, l = greedy_action(q, k, s, aug_index, aug_q)
            acts.append(a if l >= 0 else _greedy(q[k, s[k]], tolerance))
            partners.append(l)
        return acts, partners

    return choose


def _joint_chooser(values, n: int, joint: bool, one_learner: bool, codes):
    """Baselines: ``values(table, row)`` of each agent's own state (independent) or of the joint state's
    code (JSQ; JSAQ: one learner choosing the joint action, agent ``i``'s action digit ``i`` base 4)."""

    def choose(s):
        if not joint:
            return [_greedy(values(k, s[k:k + 1])) for k in range(n)], [-1] * n
        c = codes(s)
        if one_learner:
            ja = _greedy(values(0, c))
            return [(ja // 4**i) % 4 for i in range(n)], [-1] * n
        return [_greedy(values(k, c)) for k in range(n)], [-1] * n

    return choose


def _code(states: np.ndarray, base: int) -> int:
    from deepcq.tabular.kernels import joint_code

    return int(joint_code(np.asarray(states, np.int64), base))


def load_policy(path: str | Path, trial: int = 0) -> Policy:
    """Trial ``trial``'s greedy policy from the run in ``path``: tabular runs and mlp runs of every
    method (CQ family, baselines, and the deep family iql/vdn/qmix)."""
    run = load_run(path)
    run.records(trial)  # the trial finished
    game = run.game()
    method, backend = run.config["method"]["name"], run.config["backend"]["name"]
    from deepcq.methods import get_method

    family = get_method(method).family
    what = f"{method} {backend}"
    if backend == "tabular":
        return _tabular_policy(run, trial, game, family, what)
    if backend == "mlp":
        return _mlp_policy(run, trial, game, family, what)
    raise ConfigError(f"load_policy reads tabular and mlp runs; {path} is a {backend} run")


def _no_tables(run: Run, trial: int) -> ConfigError:
    return ConfigError(f"trial {trial} of {run.path} kept no learned values (the run's save_tables is "
                       f"{run.config.get('save_tables', 'all')}); choose a trial that did")


def _tabular_policy(run: Run, trial: int, game, family: str, what: str) -> Policy:
    from deepcq.runs.run import load_tables

    tables = load_tables(run.path, trial)
    if "q" not in tables:
        raise _no_tables(run, trial)
    q, n = tables["q"], game.n_agents
    if family == "cq" or family == "independent":
        choose = _cq_chooser(q, tables.get("aug_pairs", np.zeros((0, 5), np.int64)),
                             tables.get("aug_q", np.zeros((0, 4))))
        return Policy(run, trial, game, choose, what)
    # the tabular joint state codes each agent by its cell when the target is fixed, else by its local state
    if game.random_placement:
        codes = lambda s: _code(s, game.n_states)  # noqa: E731
    else:
        cell_of = np.zeros(game.n_states, np.int64)
        for c in range(game.n_cells):
            cell_of[game.state_of(c)] = c
        codes = lambda s: _code(cell_of[s], game.n_cells)  # noqa: E731
    choose = _joint_chooser(lambda t, row: q[t, row], n, True, family == "jsaq", codes)
    return Policy(run, trial, game, choose, what)


def _checkpoint(run: Run, trial: int, game) -> tuple[dict, dict]:
    """The trial's checkpoint and its architecture (from the file; from the run's config for files
    written before checkpoints carried it)."""
    import torch

    from deepcq.neural.checkpoint import KEY, architecture
    from deepcq.runs.run import DamagedFile, trial_path

    path = trial_path(run.path, trial).with_suffix(".pt")
    if not path.is_file():
        raise _no_tables(run, trial)
    try:
        saved = torch.load(path, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable checkpoint is one line
        raise DamagedFile(f"{path} is damaged ({type(exc).__name__})") from None
    return saved, saved.get(KEY) or architecture(run.config, game)


def _mlp_policy(run: Run, trial: int, game, family: str, what: str) -> Policy:
    import torch

    from deepcq.neural.checkpoint import networks

    saved, arch = _checkpoint(run, trial, game)
    nets = networks(saved, arch)
    n, S = game.n_agents, game.n_states
    if family == "cq":  # the values the learner acted on, tabulated when the trial was saved
        choose = _cq_chooser(saved["q"].numpy(), saved["aug_pairs"].numpy(), saved["aug_q"].numpy(),
                             arch["backend"].get("tie_tolerance", 0.0))
        return Policy(run, trial, game, choose, what, nets)
    if family == "deep":
        from deepcq.neural.marl import AgentInput

        encode = AgentInput(n, S, with_index=arch["q_net"]["share_params"])

        @torch.no_grad()
        def choose(s):
            values = nets["q_net"](encode(torch.as_tensor(s)[None]))[0].numpy()  # [n, 4]
            return [_greedy(values[k]) for k in range(n)], [-1] * n

        return Policy(run, trial, game, choose, what, nets)
    # baselines: the saved values at every input when the checkpoint has them, else the networks
    joint = family != "independent"
    codes = lambda s: _code(s, S)  # noqa: E731 - the mlp joint code: local states in base S
    if "q" in saved:
        q = saved["q"].numpy()
        values = lambda t, row: q[t, row[0]] if not joint else q[t, row]  # noqa: E731
    else:
        inputs = _net_inputs(game, arch["nets"]["features"], joint)

        @torch.no_grad()
        def values(t, row):
            s = row if not joint else np.array([(row // S**i) % S for i in range(n)])
            return nets["nets"][t](inputs(t, s)).numpy()

    return Policy(run, trial, game, _joint_chooser(values, n, joint, family == "jsaq", codes), what, nets)


def _net_inputs(game, features: str, joint: bool):
    """A baseline network's input at local states ``s`` (its agent's own, or every agent's)."""
    import torch

    from deepcq.neural.nets import compiled_features

    S = game.n_states
    own = torch.as_tensor(compiled_features(game, features)[0]) if features != "onehot" else None

    def inputs(t, s):
        if own is None:
            x = torch.zeros(len(s) * S)
            x[torch.arange(len(s)) * S + torch.as_tensor(s)] = 1.0
            return x
        return own[t, int(s[0])] if not joint else torch.cat([own[i, int(s[i])] for i in range(len(s))])

    return inputs
