"""The prelearning cache: the tabular single-agent tables every backend's CQ family starts from, on disk.

Prelearning is the costly, shared part of a run (the thesis: 10,000 episodes per agent, once per
game), so its tables are kept under a key of everything that affects them (:func:`game_digest`) and
reused by the trials of a run, the methods on a game and later runs.  The mlp backend keys its
prelearned networks on the same digest.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from deepcq import io as dio
from deepcq.envs.game import Game, hash_game
from deepcq.params import AUTO_FIELDS, Prelearn
from deepcq.results import DAMAGED, Prelearned
from deepcq.tabular import routes
from deepcq.tabular.learner import prelearn


def game_digest(game: Game, pre: Prelearn, seed: int) -> str:
    """The prelearning cache's key: the game, the prelearning parameters and the seed.  Under
    ``stop=fixed`` the auto-only fields are left out, and the window when it is the thesis's 20, so
    the key (and every cache) is what it was before they existed."""
    fields = dataclasses.asdict(pre)
    if pre.stop == "fixed":
        fields = {k: v for k, v in fields.items() if k not in AUTO_FIELDS}
    if pre.window == 20:
        del fields["window"]
    if not fields["settle"]:  # off: the key it had before the field existed
        del fields["settle"]
    h = hashlib.sha256()
    hash_game(h, game)
    h.update(json.dumps([game.kind, game.target, game.max_steps, game.random_placement, game.n_agents,
                         fields, seed]).encode())
    return h.hexdigest()[:20]


def cached_prelearn(game: Game, pre: Prelearn, seed: int, cache_dir: Path | None, show: bool = False) -> Prelearned:
    """Prelearned tables, cached by every parameter that affects them (never reused across others);
    ``show``: a progress bar while they are computed.  One warning line on stderr where an agent's
    greedy route misses its goal (:mod:`deepcq.tabular.routes`; the tables are returned all the same)."""
    result = _cached(game, pre, seed, cache_dir, show)
    line = routes.warning(game, result.q, pre.episodes, pre.stop)
    if line is not None:
        print(line, file=sys.stderr)
    return result


def _cached(game: Game, pre: Prelearn, seed: int, cache_dir: Path | None, show: bool) -> Prelearned:
    if cache_dir is None:
        return _prelearn_shown(game, pre, seed, show)
    path = Path(cache_dir) / f"{game.name}-{game_digest(game, pre, seed)}.npz"
    if path.exists():
        try:
            with np.load(path) as z:
                return Prelearned(z["q"], z["er"], z["er_n"], z["steps"])
        except DAMAGED as exc:
            warn_damaged_cache(path, exc)
    result = _prelearn_shown(game, pre, seed, show)
    dio.savez(path, **dataclasses.asdict(result))
    return result


def _prelearn_shown(game: Game, pre: Prelearn, seed: int, show: bool) -> Prelearned:
    from tqdm import tqdm

    runs = 1 if game.kind == "pursuit" else game.n_agents
    with tqdm(total=runs * pre.episodes, desc=f"prelearning {game.name} (tables, seed {seed})", unit="ep",
              disable=not show, leave=False) as bar:
        return prelearn(game, pre, seed, progress=bar.update)


def warn_damaged_cache(path: Path, exc: Exception) -> None:
    """One warning line; the caller recomputes the entry and writes it anew (atomically)."""
    print(f"warning: damaged prelearning cache {path} ({type(exc).__name__}); recomputing it", file=sys.stderr)
