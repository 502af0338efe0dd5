"""The game an ``env`` config group describes (``configs/env/*.yaml``: ``kind`` maze, pursuit or generated
and its options), built once per process: the command line's pre-check, the run and a checkpoint's
architecture share it, so a large layout is parsed and built once."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from deepcq.envs.game import Game, maze_game, pursuit_game


def make_game(env: dict, max_steps: int = 10_000, rewards: dict | None = None) -> Game:
    """The game an ``env`` config group describes, built once per process (the CLI's pre-check and
    the run share it: a large layout is parsed and built once)."""
    key = json.dumps([env, max_steps, rewards, _layout_content(env)], sort_keys=True, default=str)
    if key not in _GAMES:
        if len(_GAMES) >= 8:
            _GAMES.pop(next(iter(_GAMES)))
        _GAMES[key] = _build_game(env, max_steps, rewards)
    return _GAMES[key]


_GAMES: dict[str, Game] = {}


def _layout_content(env: dict) -> str | None:
    """A digest of a layout file's content, so an edited file is built anew."""
    layout = env.get("layout")
    if env.get("kind") != "maze" or not isinstance(layout, str) or "\n" in layout:
        return None
    try:
        return hashlib.sha256(Path(layout).read_bytes()).hexdigest()
    except OSError:
        return None


def _build_game(env: dict, max_steps: int, rewards: dict | None) -> Game:
    kind = env.get("kind")
    if kind == "maze":
        game = maze_game(env["layout"], rewards=rewards, max_steps=max_steps)
    elif kind == "pursuit":
        game = pursuit_game(env.get("pattern"), size=env.get("size", 7), n_agents=env.get("n_agents"),
                            rewards=rewards, max_steps=max_steps)
    elif kind == "generated":
        from deepcq.envs.generated import generated_game

        game = generated_game(**{k: v for k, v in env.items() if k not in ("kind", "name")}, rewards=rewards,
                              max_steps=max_steps)
    else:
        raise ValueError(f"unknown env kind {kind!r}; allowed: maze, pursuit, generated")
    if env.get("name") and env["name"] not in ("maze", "pursuit", "generated"):
        game.name = env["name"]
    return game
