"""IQL, VDN and QMIX as TorchRL's own parts, on the native batched env (deepcq.envs.torchrl_env).

Each method is a per-agent Q network (``MultiAgentMLP`` over the ``"agents"`` group), a
``QValueModule`` for greedy actions, an ``EGreedyModule`` for exploration, and a TorchRL loss:
``DQNLoss`` on every agent's own reward (IQL) or ``QMixerLoss`` on the team reward with a
``VDNMixer`` (VDN) or ``QMixer`` (QMIX); targets move by ``SoftUpdate`` or ``HardUpdate``.

The networks read the agents' ``state_index`` and one-hot it themselves, so the replay buffer holds
indices rather than ``[n, S]`` one-hot observations.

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
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import EGreedyModule, MultiAgentMLP, QMixer, QValueModule, VDNMixer
from torchrl.objectives import DQNLoss, HardUpdate, QMixerLoss, SoftUpdate, ValueEstimators

from deepcq.envs.torchrl_env import GROUP, N_ACTIONS
from deepcq.neural.config import DeepConfig
from deepcq.neural.nets import ACTIVATION_CLASSES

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


@dataclasses.dataclass
class Parts:
    """One learner: ``policy`` (greedy, what the loss and a checkpoint hold), ``explore`` (the policy
    with epsilon-greedy, what the collector runs), and what trains them."""

    policy: TensorDictSequential
    q_net: nn.Module
    greedy: EGreedyModule
    explore: TensorDictSequential
    loss: DQNLoss | QMixerLoss
    mixer: nn.Module | None  # the mixer network (VDNMixer, QMixer), None for IQL
    mix: TensorDictModule | None  # the mixer as the loss runs it: chosen agent values (and state) -> team value
    updater: SoftUpdate | HardUpdate
    optimizer: torch.optim.Optimizer
    per_agent: bool  # IQL: one loss per agent, averaged over the agents still playing

    def loss_value(self, batch) -> torch.Tensor:
        """The loss of a replay batch: QMixerLoss's team TD loss, or DQNLoss's per-agent TD losses
        averaged over the agents that play at the batch's states (finished ones add no zeros to the mean)."""
        if not self.per_agent:
            return self.loss(batch)["loss"]
        per_agent = self.loss(batch)["loss"]  # [batch, n]
        playing = ~batch.get((A, "terminated")).squeeze(-1)
        return (per_agent * playing).sum() / playing.sum().clamp_min(1)

    def team_value(self, td) -> torch.Tensor:
        """The greedy team value of ``td``'s states: the mixed chosen values (VDN, QMIX), or each agent's
        own chosen value (IQL, ``[*, n, 1]``)."""
        td = self.policy(td)
        return td.get((A, "chosen_action_value")) if self.mix is None else self.mix(td).get("chosen_action_value")

    def train_step(self, batch, grad_clip: float) -> float:
        loss = self.loss_value(batch)
        self.optimizer.zero_grad()
        loss.backward()
        if grad_clip > 0:
            nn.utils.clip_grad_norm_(self.loss.parameters(), grad_clip)
        self.optimizer.step()
        self.updater.step()
        return float(loss.detach())

    def tables(self) -> dict:
        """What a trial checkpoint keeps: plain tensors, loadable with ``torch.load(weights_only=True)``."""
        out = {"q_net": _plain_state(self.q_net)}
        if self.mixer is not None and self.mixer.state_dict():  # VDN's sum has no weights
            out["mixer"] = _plain_state(self.mixer)
        return out


def _plain_state(module: nn.Module) -> dict:
    return {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}


def build(method: str, n_agents: int, n_states: int, action_spec, deep: DeepConfig, anneal_steps: int,
          device="cpu") -> Parts:
    """The parts of ``method`` (``iql``, ``vdn`` or ``qmix``) for ``n_agents`` agents with ``n_states``
    local states; ``action_spec`` is the env's ``("agents", "action")`` spec (epsilon-greedy draws
    from it), ``anneal_steps`` how many :meth:`EGreedyModule.step` units epsilon anneals over."""
    if method not in MIXERS:
        raise ValueError(f"unknown deep method {method!r}; allowed: {', '.join(MIXERS)}")
    n, S = n_agents, n_states
    shared = deep.share_params
    encode = TensorDictModule(AgentInput(n, S, with_index=shared), in_keys=[(A, "state_index")],
                              out_keys=[(A, "q_input")])
    q_net = MultiAgentMLP(S + (n if shared else 0), N_ACTIONS, n, centralized=False, share_params=shared,
                          device=device, num_cells=list(deep.hidden), activation_class=ACTIVATION_CLASSES[deep.activation])
    values = TensorDictModule(q_net, in_keys=[(A, "q_input")], out_keys=[(A, "action_value")])
    mask = TensorDictModule(PlayingMask(), in_keys=[(A, "action_value"), (A, "terminated")],
                            out_keys=[(A, "action_value")])
    pick = QValueModule(action_value_key=(A, "action_value"), action_space="categorical",
                        out_keys=[(A, "action"), (A, "action_value"), (A, "chosen_action_value")])
    policy = TensorDictSequential(encode, values, mask, pick)
    greedy = EGreedyModule(action_spec, eps_init=deep.eps_init, eps_end=deep.eps_end,
                           annealing_num_steps=max(1, anneal_steps), action_key=(A, "action"), device=device)
    explore = TensorDictSequential(policy, greedy)

    kind = MIXERS[method]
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
            mixer_net = QMixer(state_shape=(n * S,), mixing_embed_dim=deep.mixer_embed_dim, n_agents=n, device=device)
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
