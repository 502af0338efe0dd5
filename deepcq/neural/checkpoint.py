"""What an mlp trial checkpoint (``trials/trial_NNN.pt``) carries so that its networks can be rebuilt
from the file alone: an ``architecture`` entry of plain Python types (method, agents, local states,
input encoding, layer sizes, the backend's settings and the env config), beside the state dicts the
learners save (:meth:`deepcq.neural.batched.BatchedCQ.tables`, :meth:`deepcq.neural.batched_dqn.BatchedDQN.tables`,
:meth:`deepcq.neural.marl.Parts.tables`).  The file still loads with ``torch.load(weights_only=True)``.

:func:`networks` rebuilds torch modules from a checkpoint; :mod:`deepcq.api` acts with them.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

KEY = "architecture"
FORMAT = 1


def _plain(x):
    """``x`` with tuples as lists and dataclasses as dicts (what ``weights_only`` loading takes)."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        x = dataclasses.asdict(x)
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def input_widths(game, features: str) -> tuple[int, int]:
    """Widths of one agent's own-state input and of another agent's state input (``s_l`` of a pair)."""
    from deepcq.neural.nets import compiled_features

    if features == "onehot":
        return game.n_states, game.n_states
    own, other = compiled_features(game, features)
    return int(own.shape[2]), int(other.shape[1])


def architecture(cfg: dict, game) -> dict:
    """The architecture of the networks an mlp run of ``cfg`` on ``game`` trains (plain Python types)."""
    from deepcq.methods import get_method
    from deepcq.neural.config import MLPConfig

    method = get_method(cfg["method"]["name"])
    settings = MLPConfig.from_dict(cfg["backend"])
    n, S = game.n_agents, game.n_states
    arch = {"format": FORMAT, "method": method.name, "family": method.family, "n_agents": n, "n_states": S,
            "n_cells": game.n_cells, "random_placement": bool(game.random_placement),
            "backend": _plain(settings), "env": _plain(cfg["env"]), "max_steps": int(cfg["max_steps"]),
            "rewards": _plain(cfg.get("rewards"))}
    if method.family == "deep":
        deep = settings.deep
        arch["q_net"] = {"kind": "MultiAgentMLP", "n_agent_inputs": S + (n if deep.share_params else 0),
                         "n_agent_outputs": 4, "n_agents": n, "centralized": False, "share_params": deep.share_params,
                         "num_cells": list(deep.hidden), "activation": deep.activation,
                         "input": "onehot+index" if deep.share_params else "onehot"}
        if method.name == "qmix":
            arch["mixer"] = {"kind": "QMixer", "state_shape": [n * S], "mixing_embed_dim": deep.mixer_embed_dim,
                             "n_agents": n}
        return arch
    own, other = input_widths(game, settings.features)
    hidden = list(settings.hidden)
    mlp = {"kind": "MLP", "activation": settings.activation, "features": settings.features}
    if method.prelearns:
        arch["q_nets"] = {**mlp, "sizes": [own, *hidden, 4], "input": "own"}
        arch["aug_nets"] = {**mlp, "sizes": [own + other, *hidden, 4], "input": "own+other"}
    else:
        blocks = 1 if method.family == "independent" else n
        arch["nets"] = {**mlp, "sizes": [blocks * own, *hidden, 4**n if method.family == "jsaq" else 4],
                        "input": "own" if blocks == 1 else "joint"}
    return arch


def with_architecture(tables: dict, trial_file: str | Path) -> dict:
    """``tables`` plus their :data:`KEY` entry, from the run's ``config.yaml`` beside ``trials/`` (the
    runner writes it before any trial); ``tables`` unchanged when there is none."""
    import yaml

    from deepcq.envs.configured import make_game

    config = Path(trial_file).parents[1] / "config.yaml"
    if not config.is_file():
        return tables
    cfg = yaml.safe_load(config.read_text())
    return {**tables, KEY: architecture(cfg, make_game(cfg["env"], cfg["max_steps"], cfg.get("rewards")))}


def _mlp(spec: dict, state: dict):
    from torchrl.modules import MLP

    from deepcq.neural.nets import ACTIVATION_CLASSES

    sizes = spec["sizes"]
    net = MLP(in_features=sizes[0], out_features=sizes[-1], num_cells=list(sizes[1:-1]),
              activation_class=ACTIVATION_CLASSES[spec["activation"]])
    net.load_state_dict(state)
    return net.eval()


def networks(saved: dict, arch: dict) -> dict:
    """The torch modules of a checkpoint ``saved`` rebuilt from ``arch``: CQ family ``q_nets`` and
    ``aug_nets`` (lists, one per agent; ``Q_aug`` adds ``aug_offsets[row]`` of the pair's row),
    baselines ``nets`` (one per table), deep family ``q_net`` (TorchRL's ``MultiAgentMLP``) and, for
    QMIX, ``mixer``."""
    out = {}
    if arch["family"] == "deep":
        from torchrl.modules import MultiAgentMLP, QMixer

        from deepcq.neural.nets import ACTIVATION_CLASSES

        spec = {k: v for k, v in arch["q_net"].items() if k not in ("kind", "activation", "input")}
        out["q_net"] = MultiAgentMLP(**spec, activation_class=ACTIVATION_CLASSES[arch["q_net"]["activation"]])
        out["q_net"].load_state_dict(saved["q_net"])
        out["q_net"].eval()
        if "mixer" in arch:
            spec = {k: v for k, v in arch["mixer"].items() if k != "kind"}
            out["mixer"] = QMixer(**{**spec, "state_shape": tuple(spec["state_shape"])})
            out["mixer"].load_state_dict(saved["mixer"])
        return out
    for name in ("q_nets", "aug_nets", "nets"):
        if name in arch:
            out[name] = [_mlp(arch[name], state) for state in saved[name]]
    return out
