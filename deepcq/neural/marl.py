"""IQL, VDN and QMIX as TorchRL's own parts, on the native batched env (deepcq.envs.torchrl_env).

Each method is a per-agent Q network (``MultiAgentMLP`` over the ``"agents"`` group), a
``QValueModule`` for greedy actions, an ``EGreedyModule`` for exploration, and a TorchRL loss:
``DQNLoss`` on every agent's own reward (IQL) or ``QMixerLoss`` on the team reward with a
``VDNMixer`` (VDN) or ``QMixer`` (QMIX); targets move by ``SoftUpdate`` or ``HardUpdate``.

The networks read the agents' ``state_index`` and one-hot it themselves, so the replay buffer holds
indices rather than ``[n, S]`` one-hot observations.

**Trials together** (``backend.batch_trials``): the Q network and the mixer hold one copy per trial,
each built with the trial's seed (:class:`deepcq.neural.seed_stack.SeedStacked`), and every batch
the loss sees is seed-major (trial ``s``'s samples in the ``s``-th block).  The loss's mean over the
batch times the number of trials is the sum of the trials' own means, so each copy's gradient is the
one its trial alone would have had; gradients are clipped per trial.

**Finished agents** (docs/deep_baselines_methods.md, "Finished agents"): an agent that has finished
(``("agents", "terminated")``: on its goal in a maze) has every action value set to 0 by :class:`PlayingMask` before
``QValueModule`` picks from them, in the online and the target network alike. So its chosen Q enters
the VDN sum and the QMIX mixer as an exact 0 whatever its network says, and the TD target of the
step on which it finishes does not bootstrap from the states after it (its next value is 0). An
agent cut off by ``max_steps`` has not finished: it keeps its values, and the target bootstraps
from them as DQN does at a truncation.
"""

from __future__ import annotations

import dataclasses

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.modules import EGreedyModule, MultiAgentMLP, QMixer, QValueModule, VDNMixer
from torchrl.objectives import DQNLoss, HardUpdate, QMixerLoss, SoftUpdate, ValueEstimators

from deepcq.envs.torchrl_env import GROUP, N_ACTIONS
from deepcq.neural.config import DeepConfig
from deepcq.neural.nets import ACTIVATION_CLASSES
from deepcq.neural.seed_stack import SeedStacked, clip_per_block

A = GROUP  # the env's one group of agents
#: the deep methods and their mixers (IQL has none: each agent is its own DQN)
MIXERS = {"iql": None, "vdn": "vdn", "qmix": "qmix"}


class PlayingMask(nn.Module):
    """Action values of agents that have finished (on their goal) replaced by exact zeros.

    ``torch.where``, not a product, so that not even a NaN or an infinity from a finished agent's
    network reaches the mixer, and no gradient flows into that output."""

    def forward(self, action_value: torch.Tensor, terminated: torch.Tensor) -> torch.Tensor:
        return torch.where(terminated, torch.zeros((), dtype=action_value.dtype), action_value)


class AgentInput(nn.Module):
    """The one-hot of each agent's local state, followed by the one-hot of its index when the agents
    share one network (their local states alone do not say whose goal they head for)."""

    def __init__(self, n_agents: int, n_states: int, with_index: bool):
        super().__init__()
        self.n_states = n_states
        self.register_buffer("index", torch.eye(n_agents) if with_index else torch.zeros(n_agents, 0),
                             persistent=False)

    def forward(self, state_index: torch.Tensor) -> torch.Tensor:
        own = nn.functional.one_hot(state_index, self.n_states).to(torch.float32)
        return torch.cat([own, self.index.expand(*own.shape[:-1], self.index.shape[-1])], dim=-1)


class JointState(nn.Module):
    """QMIX's global state: every agent's one-hot local state, concatenated (BenchMARL's choice when
    an env has no state of its own: the agents' observations)."""

    def __init__(self, n_states: int):
        super().__init__()
        self.n_states = n_states

    def forward(self, state_index: torch.Tensor) -> torch.Tensor:
        return nn.functional.one_hot(state_index, self.n_states).to(torch.float32).flatten(-2)


class PerTrialGreedy(TensorDictModuleBase):
    """Epsilon-greedy for the trials of a batch: TorchRL's ``EGreedyModule`` on each trial's block of
    the env's copies, with the trial's own epsilon schedule and its own random stream (torch's CPU
    generator state, continued from the draws that initialised its networks), so that a trial explores
    as it would alone."""

    def __init__(self, greedies: list[EGreedyModule], states: list[torch.Tensor]):
        super().__init__()
        self.greedies = nn.ModuleList(greedies)
        self.states = states
        self.in_keys, self.out_keys = greedies[0].in_keys, greedies[0].out_keys
        self.action_key = greedies[0].action_key

    def forward(self, tensordict):
        S = len(self.greedies)
        E = tensordict.shape[0] // S
        actions = []
        for s, greedy in enumerate(self.greedies):
            with torch.random.fork_rng(devices=[]):
                torch.set_rng_state(self.states[s])
                actions.append(greedy(tensordict[s * E:(s + 1) * E].clone(False)).get(self.action_key))
                self.states[s] = torch.get_rng_state()
        tensordict.set(self.action_key, torch.cat(actions))
        return tensordict

    def step(self, counts: list[int]) -> None:
        """Anneal trial ``s``'s epsilon by ``counts[s]`` units (frames, or finished episodes)."""
        for greedy, n in zip(self.greedies, counts):
            greedy.step(n)


@dataclasses.dataclass
class Parts:
    """One learner: ``policy`` (greedy, what the loss and a checkpoint hold), ``explore`` (the policy
    with epsilon-greedy, what the collector runs), and what trains them."""

    policy: TensorDictSequential
    q_net: SeedStacked  # one copy per trial of the batch
    greedy: PerTrialGreedy
    explore: TensorDictSequential
    loss: DQNLoss | QMixerLoss
    mixer: nn.Module | None  # the mixer network (VDNMixer; QMixer, one copy per trial), None for IQL
    mix: TensorDictModule | None  # the mixer as the loss runs it: chosen agent values (and state) -> team value
    updater: SoftUpdate | HardUpdate
    optimizer: torch.optim.Optimizer
    per_agent: bool  # IQL: one loss per agent, averaged over the agents still playing

    @property
    def trials(self) -> int:
        return self.q_net.S

    def loss_value(self, batch) -> torch.Tensor:
        """The loss of a seed-major replay batch, summed over the trials: each trial's QMixerLoss team TD
        loss, or its DQNLoss per-agent TD losses averaged over the agents that play at the batch's
        states (finished ones add no zeros to the mean)."""
        S = self.trials
        if not self.per_agent:
            return self.loss(batch)["loss"] * S  # the mean over S equal blocks, times S
        per_agent = self.loss(batch)["loss"].reshape(S, -1)  # [S, batch * n]
        playing = ~batch.get((A, "terminated")).squeeze(-1).reshape(S, -1)
        return ((per_agent * playing).sum(1) / playing.sum(1).clamp_min(1)).sum()

    def team_value(self, td) -> torch.Tensor:
        """The greedy team value of ``td``'s states: the mixed chosen values (VDN, QMIX), or each agent's
        own chosen value (IQL, ``[*, n, 1]``)."""
        td = self.policy(td)
        return td.get((A, "chosen_action_value")) if self.mix is None else self.mix(td).get("chosen_action_value")

    def train_step(self, batch, grad_clip: float) -> float:
        loss = self.loss_value(batch)
        self.optimizer.zero_grad()
        loss.backward()
        if grad_clip > 0:  # each trial's gradient norm, as clip_grad_norm_ takes one trial's
            clip_per_block([p.grad for p in self.loss.parameters() if p.grad is not None], self.trials, grad_clip)
        self.optimizer.step()
        self.updater.step()
        return float(loss.detach())

    def tables(self, s: int = 0) -> dict:
        """What trial ``s``'s checkpoint keeps: plain tensors in the layout of one network, loadable with
        ``torch.load(weights_only=True)``."""
        out = {"q_net": self.q_net.state_of(s), "epsilon": self.greedy.greedies[s].eps.detach().cpu().clone()}
        if isinstance(self.mixer, SeedStacked):  # VDN's sum has no weights
            out["mixer"] = self.mixer.state_of(s)
        return out


def build(method: str, n_agents: int, n_states: int, action_spec, deep: DeepConfig, anneal_steps: int | list[int],
          device="cpu", seeds: list[int] | None = None) -> Parts:
    """The parts of ``method`` (``iql``, ``vdn`` or ``qmix``) for ``n_agents`` agents with ``n_states``
    local states; ``action_spec`` is the env's ``("agents", "action")`` spec (epsilon-greedy draws
    from it), ``anneal_steps`` how many :meth:`EGreedyModule.step` units epsilon anneals over (one
    number, or one per trial).
    ``seeds``: one network (and QMIX mixer) per trial, initialised from torch's generator seeded with
    the trial's seed; None: one, from the generator as it stands."""
    if method not in MIXERS:
        raise ValueError(f"unknown deep method {method!r}; allowed: {', '.join(MIXERS)}")
    n, S = n_agents, n_states
    shared = deep.share_params
    kind = MIXERS[method]
    q_nets, mixer_nets, streams = [], [], []
    for seed in seeds if seeds is not None else [None]:
        if seed is not None:
            torch.manual_seed(seed)
        q_nets.append(MultiAgentMLP(S + (n if shared else 0), N_ACTIONS, n, centralized=False, share_params=shared,
                                    device=device, num_cells=list(deep.hidden),
                                    activation_class=ACTIVATION_CLASSES[deep.activation]))
        if kind == "qmix":
            mixer_nets.append(QMixer(state_shape=(n * S,), mixing_embed_dim=deep.mixer_embed_dim, n_agents=n,
                                     device=device))
        streams.append(torch.get_rng_state())  # the trial's exploration continues its stream
    q_net = SeedStacked(q_nets)
    encode = TensorDictModule(AgentInput(n, S, with_index=shared), in_keys=[(A, "state_index")],
                              out_keys=[(A, "q_input")])
    values = TensorDictModule(q_net, in_keys=[(A, "q_input")], out_keys=[(A, "action_value")])
    mask = TensorDictModule(PlayingMask(), in_keys=[(A, "action_value"), (A, "terminated")],
                            out_keys=[(A, "action_value")])
    pick = QValueModule(action_value_key=(A, "action_value"), action_space="categorical",
                        out_keys=[(A, "action"), (A, "action_value"), (A, "chosen_action_value")])
    policy = TensorDictSequential(encode, values, mask, pick)
    anneals = anneal_steps if isinstance(anneal_steps, list) else [anneal_steps] * len(streams)
    greedy = PerTrialGreedy([EGreedyModule(action_spec[0], eps_init=deep.eps_init, eps_end=deep.eps_end,
                                           annealing_num_steps=max(1, k), action_key=(A, "action"),
                                           device=device) for k in anneals], streams)
    explore = TensorDictSequential(policy, greedy)

    mixer_net = mixer = None
    if kind is None:
        loss = DQNLoss(policy, loss_function=deep.loss, delay_value=True, action_space="categorical", reduction="none")
        loss.set_keys(reward=(A, "reward"), action=(A, "action"), done=(A, "done"), terminated=(A, "terminated"),
                      action_value=(A, "action_value"), value=(A, "chosen_action_value"), priority=(A, "td_error"))
    else:
        if kind == "vdn":
            mixer_net = VDNMixer(n_agents=n, device=device)
            mixer = TensorDictModule(mixer_net, in_keys=[(A, "chosen_action_value")], out_keys=["chosen_action_value"])
        else:
            mixer_net = SeedStacked(mixer_nets)
            mixer = TensorDictSequential(
                TensorDictModule(JointState(S), in_keys=[(A, "state_index")], out_keys=["state"]),
                TensorDictModule(mixer_net, in_keys=[(A, "chosen_action_value"), "state"],
                                 out_keys=["chosen_action_value"]))
        loss = QMixerLoss(policy, mixer, loss_function=deep.loss, delay_value=True, action_space="categorical")
        loss.set_keys(reward="reward", action=(A, "action"), done="done", terminated="terminated",
                      action_value=(A, "action_value"), local_value=(A, "chosen_action_value"),
                      global_value="chosen_action_value", priority="td_error")
    loss.make_value_estimator(ValueEstimators.TD0, gamma=deep.gamma)
    if deep.target_update == "soft":
        updater = SoftUpdate(loss, tau=deep.tau)
    else:
        updater = HardUpdate(loss, value_network_update_interval=deep.target_period)
    optimizer = torch.optim.Adam(loss.parameters(), lr=deep.lr, eps=deep.adam_eps)
    return Parts(policy, q_net, greedy, explore, loss, mixer_net, mixer, updater, optimizer, per_agent=kind is None)
