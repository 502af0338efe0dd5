"""Every game as a native, batched TorchRL environment: ``make("isr", batch_size=256)``.

``B`` copies of a game step together in one numba call of :func:`deepcq.envs.dynamics.joint_step_into`,
the rules the learners and the PettingZoo env run, so they cannot drift; episodes start as the
PettingZoo env starts them (:meth:`deepcq.envs.game.Game.initial`).  The class adds only TorchRL's
layout (one group ``"agents"``), auto-reset of done sub-environments, and seeding.  Going through
``PettingZooWrapper`` instead costs a Python step per copy and dictionaries per agent
(docs/torchrl_env.md has the speeds and keys).

A sub-environment whose episode ended (every agent done, or ``max_steps`` steps) stays ended, with
rewards 0, until it is reset; TorchRL's ``rollout`` and collectors reset it on the next step.

One reward key, so that TorchRL's ``env.reward_key`` (``RewardSum(in_keys=[env.reward_key])``,
``loss.set_keys(reward=env.reward_key)``) works: each agent's own ``("agents", "reward")`` by default, or
with ``team_reward=True`` the team's ``"reward"`` (the sum of the agents' rewards) instead.  ``env.done_key``
and ``env.terminated_key`` name the done flags at the same level (TorchRL's own ``done_key`` refuses any
env that has ``terminated`` and ``truncated`` besides ``done``).  Actions are integer indices
``[B, n]``, or one-hot ``[B, n, 4]`` with ``categorical_actions=False``; anything else is refused in one line.
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase

from deepcq import numba_cache
from deepcq.envs.dynamics import joint_step_into, local_state
from deepcq.envs.game import THESIS_GAMES, Game, pursuit_game, thesis_game
from deepcq.envs.layout import ACTIONS

GROUP = "agents"
N_ACTIONS = len(ACTIONS)
#: ``make`` takes these names: the five mazes, the thesis's seven pursuit patterns, and the default
#: ``generated`` (32 x 32, 4 agents) and ``pursuit_large`` (15 x 15, 3 agents) games of ``configs/env``.
GAMES = THESIS_GAMES + ("generated", "pursuit_large")
RUNNING, TERMINATED, TRUNCATED = 0, 1, 2

_previous_cache = numba_cache.key_on(__name__, "deepcq.envs.dynamics")


@njit(cache=True, inline="always")
def _write(b, cell_rc, height, width, pos, active, target, status, term_agent, state_index, obs, mask,
           a_term, a_trunc, a_done, term, trunc, done):
    """Sub-environment ``b``'s observation and done flags, read from its state."""
    n = pos.shape[1]
    for i in range(n):
        s = local_state(cell_rc, height, width, pos[b, i], target[b])
        state_index[b, i] = s
        obs[b, i, s] = 1.0
        mask[b, i] = active[b, i]
        a_term[b, i, 0] = term_agent[b, i]
        a_trunc[b, i, 0] = status[b] == TRUNCATED and not term_agent[b, i]
        a_done[b, i, 0] = a_term[b, i, 0] or a_trunc[b, i, 0]
    term[b, 0] = status[b] == TERMINATED
    trunc[b, 0] = status[b] == TRUNCATED
    done[b, 0] = status[b] != RUNNING


@njit(cache=True, _nrt=False)
def _step_batch(nbr, cell_rc, height, width, goals, rewards, max_steps,
                pos, active, target, t, status, term_agent, last_coll, actions, go,
                state_index, obs, reward, team, collided, mask, a_term, a_trunc, a_done, term, trunc, done,
                new_pos, step_reward, coll, scratch_int, scratch_bool):
    """One joint step of every running sub-environment with ``go[b]``; returns -1, or the flat index
    ``b * n + i`` of the first playing agent whose action is not in 0..3 (then nothing was stepped)."""
    B, n = pos.shape
    for b in range(B):
        if go[b] and status[b] == RUNNING:
            for i in range(n):
                if active[b, i] and (actions[b, i] < 0 or actions[b, i] >= 4):
                    return b * n + i
    for b in range(B):
        total = 0.0
        if go[b] and status[b] == RUNNING:
            ended = joint_step_into(nbr, cell_rc, goals, target[b], rewards, pos[b], active[b], actions[b], new_pos,
                                    step_reward, coll, scratch_int, scratch_bool)
            t[b] += 1
            for i in range(n):
                term_agent[b, i] = not active[b, i]  # on its goal (mazes), or the episode ended
                reward[b, i, 0] = step_reward[i]
                last_coll[b, i] = coll[i]
                total += step_reward[i]
            if ended:
                status[b] = TERMINATED
            elif t[b] >= max_steps:
                status[b] = TRUNCATED
                for i in range(n):
                    active[b, i] = False
        else:
            for i in range(n):
                reward[b, i, 0] = 0.0
                last_coll[b, i] = False
        team[b, 0] = total
        for i in range(n):
            collided[b, i] = last_coll[b, i]
        _write(b, cell_rc, height, width, pos, active, target, status, term_agent, state_index, obs, mask,
               a_term, a_trunc, a_done, term, trunc, done)
    return -1


@njit(cache=True, _nrt=False)
def _reset_batch(cell_rc, height, width, which, start_pos, start_target,
                 pos, active, target, t, status, term_agent, last_coll,
                 state_index, obs, collided, mask, a_term, a_trunc, a_done, term, trunc, done):
    """New episodes from ``start_pos``/``start_target`` in the sub-environments with ``which[b]``;
    the others' entries as their last step left them."""
    B, n = pos.shape
    for b in range(B):
        if which[b]:
            target[b] = start_target[b]
            t[b] = 0
            status[b] = RUNNING
            for i in range(n):
                pos[b, i] = start_pos[b, i]
                active[b, i] = True
                term_agent[b, i] = False
                last_coll[b, i] = False
        for i in range(n):
            collided[b, i] = last_coll[b, i]
        _write(b, cell_rc, height, width, pos, active, target, status, term_agent, state_index, obs, mask,
               a_term, a_trunc, a_done, term, trunc, done)


numba_cache.restore(_previous_cache)


def game_by_name(name: str) -> Game:
    """One of :data:`GAMES`, built as ``configs/env/<name>.yaml`` builds it."""
    game = thesis_game(name)
    if game is not None:
        return game
    if name == "generated":
        from deepcq.envs.generated import generated_game

        return generated_game(size=32, n_agents=4, seed=0, goal_mode="swap")
    if name == "pursuit_large":
        return pursuit_game(None, size=15, n_agents=3)
    raise ValueError(f"unknown game {name!r}; allowed: {', '.join(GAMES)}, or a deepcq.envs.game.Game")


def _positive_int(what: str, value, allowed: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{what} must be {allowed}, got {value!r}")
    return int(value)


class GridTorchEnv(EnvBase):
    """``batch_size`` copies of a game stepped together; keys and shapes in docs/torchrl_env.md.

    The game's state lives in numpy arrays on the host (the numba kernels need them); each step and
    reset returns fresh tensors (TorchRL's rollouts keep them), moved to ``device`` when it is not the CPU.
    """

    def __init__(self, game: Game, batch_size: int, max_steps: int | None = None, device="cpu",
                 seed: int | list[int] | None = None, team_reward: bool = False, categorical_actions: bool = True):
        B = _positive_int("batch_size", batch_size, "a positive integer (the number of game copies)")
        max_steps = game.max_steps if max_steps is None else _positive_int("max_steps", max_steps, "a positive integer")
        for name, flag in (("team_reward", team_reward), ("categorical_actions", categorical_actions)):
            if not isinstance(flag, bool):
                raise ValueError(f"{name} must be True or False, got {flag!r}")
        super().__init__(device=device, batch_size=torch.Size([B]))
        self.game, self.max_steps = game, max_steps
        self.team_reward, self.categorical_actions = team_reward, categorical_actions
        n, S = game.n_agents, game.n_states
        self.n_agents, self.n_states = n, S
        self._host = self.device.type == "cpu"
        self._cells = (game.nbr, game.cell_rc, game.height, game.width)
        self._start_pos = np.zeros((B, n), np.int64)  # random placements: drawn anew at each reset
        self._start_target = np.full(B, game.target, np.int64)
        if not game.random_placement:
            self._start_pos[:] = game.starts
        self.pos = np.zeros((B, n), np.int64)
        self.active = np.zeros((B, n), np.bool_)
        self.target = np.full(B, game.target, np.int64)
        self.t = np.zeros(B, np.int64)
        self.status = np.full(B, TERMINATED, np.int64)
        self.term_agent = np.ones((B, n), np.bool_)
        self.collided = np.zeros((B, n), np.bool_)
        self._all = np.ones(B, np.bool_)
        self._scratch = (np.empty(n, np.int64), np.empty(n, np.float64), np.empty(n, np.bool_),
                         np.empty(n, np.int64), np.empty((4, n), np.bool_))
        self._rngs: list[np.random.Generator] = []
        self._make_specs()
        self._reset_keys_out = frozenset(self.observation_spec.keys(True, True)) | frozenset(self.done_keys)
        self._set_seed(seed)

    def _make_specs(self) -> None:
        B, n, S = self.batch_size[0], self.n_agents, self.n_states
        flag = dict(n=2, dtype=torch.bool, device=self.device)
        self.observation_spec = Composite({GROUP: Composite(
            observation=Bounded(0.0, 1.0, (B, n, S), dtype=torch.float32, device=self.device),
            state_index=Categorical(S, (B, n), dtype=torch.int64, device=self.device),
            mask=Categorical(shape=(B, n), **flag), collisions=Categorical(shape=(B, n), **flag),
            shape=(B, n), device=self.device)}, shape=(B,), device=self.device)
        action = (Categorical(N_ACTIONS, (B, n), dtype=torch.int64, device=self.device) if self.categorical_actions
                  else OneHot(N_ACTIONS, (B, n, N_ACTIONS), dtype=torch.int64, device=self.device))
        self.action_spec = Composite({GROUP: Composite(action=action, shape=(B, n), device=self.device)},
                                     shape=(B,), device=self.device)
        if self.team_reward:
            rewards = {"reward": Unbounded((B, 1), device=self.device)}
        else:
            rewards = {GROUP: Composite(reward=Unbounded((B, n, 1), device=self.device), shape=(B, n),
                                        device=self.device)}
        self.reward_spec = Composite(rewards, shape=(B,), device=self.device)
        self.done_spec = Composite(
            {GROUP: Composite({k: Categorical(shape=(B, n, 1), **flag) for k in ("done", "terminated", "truncated")},
                              shape=(B, n), device=self.device),
             **{k: Categorical(shape=(B, 1), **flag) for k in ("done", "terminated", "truncated")}},
            shape=(B,), device=self.device)

    def _set_seed(self, seed: int | list[int] | None) -> None:
        """One numpy generator per sub-environment, spawned from ``seed``: sub-environment ``b`` places
        its agents as ``GridParallelEnv.start(np.random.default_rng(SeedSequence(seed).spawn(B)[b]))``.
        A list of ``G`` seeds (the trials of a batch) splits the ``B`` copies into ``G`` equal blocks,
        block ``g`` spawned from ``seeds[g]`` as an env of ``B / G`` copies with that seed would be."""
        seeds = seed if isinstance(seed, (list, tuple)) else [seed]
        B, G = self.batch_size[0], len(seeds)
        if B % G:
            raise ValueError(f"batch_size {B} is not a multiple of the {G} seeds given")
        self._rngs = [np.random.default_rng(c) for s in seeds for c in np.random.SeedSequence(s).spawn(B // G)]

    def _outputs(self, stepping: bool) -> dict:
        """Fresh arrays for one step's (or reset's) entries, shaped as the specs."""
        B, n, S = self.batch_size[0], self.n_agents, self.n_states
        out = {"state_index": np.empty((B, n), np.int64), "observation": np.zeros((B, n, S), np.float32)}
        if stepping:
            out["reward"], out["team"] = np.empty((B, n, 1), np.float32), np.empty((B, 1), np.float32)
        for k in ("collisions", "mask"):
            out[k] = np.empty((B, n), np.bool_)
        for k in ("a_term", "a_trunc", "a_done"):
            out[k] = np.empty((B, n, 1), np.bool_)
        for k in ("term", "trunc", "done"):
            out[k] = np.empty((B, 1), np.bool_)
        return out

    def _tensordict(self, out: dict) -> TensorDictBase:
        B, n = self.batch_size[0], self.n_agents
        t = {k: torch.from_numpy(v) for k, v in out.items()}
        agents = {"observation": t["observation"], "state_index": t["state_index"], "mask": t["mask"],
                  "collisions": t["collisions"], "done": t["a_done"], "terminated": t["a_term"],
                  "truncated": t["a_trunc"]}
        if "reward" in t and not self.team_reward:
            agents["reward"] = t["reward"]
        root = {GROUP: TensorDict._new_unsafe(agents, batch_size=torch.Size([B, n])),
                "done": t["done"], "terminated": t["term"], "truncated": t["trunc"]}
        if "team" in t and self.team_reward:
            root["reward"] = t["team"]
        td = TensorDict._new_unsafe(root, batch_size=self.batch_size)
        return td if self._host else td.to(self.device, non_blocking=True)

    def _state(self) -> tuple:
        return self.pos, self.active, self.target, self.t, self.status, self.term_agent, self.collided

    def _host_array(self, tensor: torch.Tensor, dtype) -> np.ndarray:
        if tensor.device.type != "cpu":
            tensor = tensor.cpu()
        return tensor.to(dtype).numpy() if tensor.dtype != dtype else tensor.numpy()

    @property
    def done_key(self):
        """The done flag beside :attr:`reward_key`: ``("agents", "done")``, or ``"done"`` with ``team_reward``."""
        return "done" if self.team_reward else (GROUP, "done")

    @property
    def terminated_key(self):
        """The terminated flag beside :attr:`reward_key` (value estimators bootstrap on it)."""
        return "terminated" if self.team_reward else (GROUP, "terminated")

    def _action_indices(self, action: torch.Tensor) -> np.ndarray:
        """The actions as host ``int64`` indices ``[B, n]``; -1 where a one-hot row is not one-hot. Float
        and bool actions are refused: a cast would take 1.7 as 1 and True as 1."""
        B, n = self.pos.shape
        want = (B, n) if self.categorical_actions else (B, n, N_ACTIONS)
        if tuple(action.shape) != want:
            hint = (" (one-hot actions need make(..., categorical_actions=False))"
                    if self.categorical_actions and tuple(action.shape) == (B, n, N_ACTIONS) else "")
            form = "indices" if self.categorical_actions else "one-hot"
            raise ValueError(f"actions must have shape {list(want)} ({form} per sub-environment and agent), "
                             f"got {list(action.shape)}{hint}")
        if self.categorical_actions:
            if action.dtype.is_floating_point or action.dtype.is_complex or action.dtype == torch.bool:
                raise ValueError(f"actions must be integers 0..3 (0 left, 1 down, 2 right, 3 up) in an integer "
                                 f"tensor, got dtype {action.dtype}")
            return self._host_array(action, torch.int64)
        if action.dtype.is_complex:
            raise ValueError(f"one-hot actions must be 0/1 entries, got dtype {action.dtype}")
        one_hot = ((action == 0) | (action == 1)).all(-1) & (action.sum(-1) == 1)
        return self._host_array(torch.where(one_hot, action.to(torch.int64).argmax(-1), -1), torch.int64)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((GROUP, "action"))
        actions = self._action_indices(action)
        partial = tensordict.get("_step", None)
        go = self._all if partial is None else self._host_array(partial, torch.bool).reshape(-1)
        out = self._outputs(stepping=True)
        g = self.game
        bad = _step_batch(*self._cells, g.goals, g.rewards, self.max_steps, *self._state(), actions, go,
                          out["state_index"], out["observation"], out["reward"], out["team"], out["collisions"],
                          out["mask"], out["a_term"], out["a_trunc"], out["a_done"], out["term"], out["trunc"],
                          out["done"], *self._scratch)
        if bad >= 0:
            b, i = divmod(bad, self.n_agents)
            if self.categorical_actions:
                raise ValueError(f"action of agent {i} in sub-environment {b} must be in 0..3 "
                                 f"(0 left, 1 down, 2 right, 3 up), got {int(actions[b, i])}")
            raise ValueError(f"action of agent {i} in sub-environment {b} must be one-hot over the 4 moves "
                             f"(left, down, right, up), got {action[b, i].tolist()}")
        return self._tensordict(out)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        which = self._all
        if tensordict is not None and "_reset" in tensordict.keys():
            which = self._host_array(tensordict.get("_reset"), torch.bool).reshape(-1)
        if self.game.random_placement:
            for b in np.flatnonzero(which):
                self._start_pos[b], self._start_target[b] = self.game.initial(self._rngs[b])
        out = self._outputs(stepping=False)
        _reset_batch(*self._cells[1:], which, self._start_pos, self._start_target, *self._state(),
                     out["state_index"], out["observation"], out["collisions"], out["mask"], out["a_term"],
                     out["a_trunc"], out["a_done"], out["term"], out["trunc"], out["done"])
        return self._tensordict(out)

    def _step_proc_data(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        """Nothing to complete: :meth:`_step` returns every reward and done key in its spec's shape
        (TorchRL's generic completion walks the specs each step, slower than the step itself)."""
        return next_tensordict

    def _reset_proc_data(self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase):
        """TorchRL's merge of a partial reset, shortened: the reset entries of sub-environments not
        reset are those they hold already, so every entry the env owns is taken whole; entries it
        does not own (a policy's) restart at 0 in the reset sub-environments, as TorchRL pads them."""
        if tensordict is None:
            return tensordict_reset
        reset = tensordict.pop("_reset", None)
        tensordict.pop((GROUP, "_reset"), None)
        if reset is not None and not bool(reset.all()):
            rows = reset.reshape(-1)
            for key in [k for k in tensordict.keys(True, True) if k not in self._reset_keys_out]:
                value = tensordict.get(key)
                tensordict.set(key, value.masked_fill(rows.reshape(-1, *[1] * (value.ndim - 1)), 0))
        return tensordict.update(tensordict_reset)

    def positions(self) -> np.ndarray:
        """Every agent's ``(row, col)`` in every sub-environment, ``[B, n_agents, 2]``."""
        return self.game.cell_rc[self.pos]


def make(game: str | Game, batch_size: int = 1, max_steps: int | None = None, device="cpu",
         seed: int | None = None, team_reward: bool = False, categorical_actions: bool = True) -> GridTorchEnv:
    """``batch_size`` copies of ``game`` (a name of :data:`GAMES` or a :class:`Game`) as a TorchRL env.

    ``max_steps`` truncates episodes (default: the game's, 10,000); ``seed`` seeds the random
    placements of games with ``random_placement`` (``pursuit_large``; the others start deterministically);
    ``team_reward``: the one reward key is the team's ``"reward"`` ``[B, 1]`` instead of each agent's;
    ``categorical_actions=False``: actions are one-hot ``[B, n, 4]``.
    """
    if isinstance(game, str):
        game = game_by_name(game)
    elif not isinstance(game, Game):
        raise ValueError(f"game must be a name ({', '.join(GAMES)}) or a deepcq.envs.game.Game, got {game!r}")
    return GridTorchEnv(game, batch_size, max_steps=max_steps, device=device, seed=seed, team_reward=team_reward,
                        categorical_actions=categorical_actions)


__all__ = ["GAMES", "GROUP", "GridTorchEnv", "game_by_name", "make"]
