"""Options of the neural (``mlp``) backend, validated once with one-line errors."""

from __future__ import annotations

import dataclasses

from deepcq.params import Checks

FEATURES = ("onehot", "coords")
ACTIVATIONS = ("relu", "tanh", "elu")
LOSSES = ("mse", "huber")
TARGET_UPDATES = ("hard", "soft")
OFFSETS = ("learned", "fixed")
DEVICES = ("cpu", "cuda")
PRELEARN_MODES = ("dqn", "fit")
PRELEARN_ENGINES = ("compiled", "torch")
#: the multi-agent training step of the CQ family and the baselines: torch (autograd, fused Adam) or compiled
#: (numba, deepcq.neural.compiled_cq and compiled_baselines; docs/neural.md "Compiled multi-agent engine")
ENGINES = ("torch", "compiled")
#: the settings the compiled engine trains with, and their one value it covers (others: refused with it)
COMPILED_COVERS = (("device", "cpu"), ("features", "onehot"))


def default_engine(method: str, features: str, device: str) -> str:
    """``backend.engine`` when not typed (``configs/backend/mlp.yaml``): compiled wherever it trains the
    run (a CQ-family method or a baseline, one-hot features, on the CPU), torch otherwise (the deep
    family, other features, a GPU).  An unknown method gets torch here and its one-line refusal later."""
    from deepcq.methods import METHODS

    m = METHODS.get(str(method))
    given = {"device": str(device), "features": str(features)}
    covered = m is not None and m.family != "deep" and all(given[k] == v for k, v in COMPILED_COVERS)
    return "compiled" if covered else "torch"


#: settings used only in the multi-agent phase (prelearning uses ``prelearn_train_every``, not ``train_every``);
#: ``deep`` (the iql/vdn/qmix settings) never prelearns either
MULTI_AGENT_ONLY = ("train_every", "offset_lr", "aug_offset", "wu_prelearned_share", "wu_lr", "batch_trials", "deep",
                    "tie_tolerance", "offset_td", "engine")
#: torchrl's ``distance_loss`` names, which DQNLoss and QMixerLoss take (BenchMARL: l2)
DEEP_LOSSES = ("l2", "smooth_l1", "l1")


@dataclasses.dataclass(frozen=True)
class DeepConfig:
    """The settings of the deep MARL methods ``iql``, ``vdn`` and ``qmix`` (``backend.deep.*``): a group
    of their own, since they share nothing with the CQ family's networks.  Defaults are BenchMARL's
    where they fit a grid on a CPU; docs/deep_baselines_methods.md gives each one's source."""

    envs: int = 32  # B: copies of the game stepped together (one native TorchRL env, deepcq.envs.torchrl_env)
    frames: int | str | None = "cq"  # frame budget (joint steps over the copies): cq = tabular GPCQ's frames on the game, prelearning included (fair budget); None = the run's episodes
    frames_cap: int | None = None  # a frame budget (``frames``, cq included) above this is cut to it: a study held to a wall time, whose page says where the cap bit; None = no cap
    steps_per_batch: int = 4  # joint steps of every copy per collection (the collector's frames_per_batch / envs)
    updates_per_batch: int = 4  # optimizer steps after each collection: one per 32 frames (BenchMARL: one per 6)
    batch_size: int = 128  # transitions per optimizer step (BenchMARL off_policy_train_batch_size)
    buffer_size: int = 100_000  # replay transitions kept (BenchMARL: 1,000,000)
    hidden: tuple = (256, 256)  # the per-agent Q network's hidden widths (BenchMARL mlp num_cells)
    activation: str = "tanh"  # BenchMARL: torch.nn.Tanh
    share_params: bool = True  # one Q network for all agents, fed the agent's index too (BenchMARL share_params)
    mixer_embed_dim: int = 32  # qmix: QMixer's mixing_embed_dim (BenchMARL qmix.yaml)
    lr: float = 1e-3  # Adam (BenchMARL: 5e-5, too slow for a short run here)
    adam_eps: float = 1e-6  # BenchMARL adam_eps
    grad_clip: float = 5.0  # max gradient norm, 0 = none (BenchMARL clip_grad_val with clip_grad_norm)
    gamma: float = 0.99  # BenchMARL gamma
    eps_init: float = 0.8  # EGreedyModule's annealed epsilon: from (BenchMARL exploration_eps_init) ...
    eps_end: float = 0.05  # ... to this (PyMARL's epsilon_finish; BenchMARL 0.01 loops: docs/deep_baselines_methods.md, "Sweep") ...
    anneal: int | None = None  # ... over this many frames; None = the first third of the budget (BenchMARL)
    target_update: str = "hard"  # HardUpdate or SoftUpdate (BenchMARL: soft, which lags at our update rate)
    tau: float = 0.005  # soft: polyak rate (BenchMARL polyak_tau)
    target_period: int = 5  # hard: optimizer steps between copies (BenchMARL hard_target_update_frequency)
    loss: str = "l2"  # BenchMARL loss_function

    def __post_init__(self):
        c = Checks(self, "backend.deep.")
        c.ints(("envs", "steps_per_batch", "updates_per_batch", "batch_size", "buffer_size", "mixer_embed_dim",
                "target_period"))
        if self.frames != "cq":
            c.ints(("frames",), optional=True, allowed="a positive integer, cq or null")
        c.ints(("anneal", "frames_cap"), optional=True)
        c.choices((("activation", ACTIVATIONS), ("target_update", TARGET_UPDATES), ("loss", DEEP_LOSSES)))
        c.hidden()
        c.numbers(("lr",), hi=10.0)
        c.numbers(("adam_eps", "tau", "gamma"), hi=1.0)
        c.numbers(("eps_init", "eps_end"), hi=1.0, lo_open=False)
        c.numbers(("grad_clip",), hi=None, lo_open=False)
        c.flags(("share_params",))
        c.buffer_holds_batch()

    @classmethod
    def from_dict(cls, d) -> "DeepConfig":
        """Build from a mapping (``backend.deep``), rejecting unknown keys in one line."""
        if isinstance(d, cls):
            return d
        if not isinstance(d, dict):
            raise ValueError(f"backend.deep must be a mapping of deep-method settings, got {d!r}")
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - fields)
        if unknown:
            raise ValueError(f"unknown backend.deep option {unknown[0]!r}; allowed: {', '.join(sorted(fields))}")
        return cls(**d)


@dataclasses.dataclass(frozen=True)
class MLPConfig:
    """Every option of the mlp backend; the defaults work on every game (see docs/neural.md)."""

    features: str = "onehot"  # onehot: local state index; coords: normalised row/col of agent and goal/target
    hidden: tuple = (64, 64)  # hidden layer widths of torchrl's MLP
    activation: str = "relu"  # the hidden layers' activation
    zero_head: bool = True  # last layer starts at 0, so every Q-value starts at 0 (docs/behaviour.md 1)
    lr: float = 1e-3  # Adam, network weights (the augmented trunks; Q_k in prelearning)
    wu_lr: float = 1e-4  # Adam, Q_k under wU (its own step size: see docs/neural.md, "wU's step size")
    offset_lr: float = 0.005  # SparseAdam, per-pair offsets of the augmented network (see docs/neural.md: 0.05 made greedy choices jitter)
    aug_offset: str = "learned"  # learned: per-pair residual trained with the network; fixed: only set at opening
    loss: str = "mse"  # the TD loss of the networks
    grad_clip: float = 10.0  # max gradient norm, 0 = none
    batch_size: int = 32  # transitions per network per training step (CQ family: each agent's network of each trial)
    train_every: int = 8  # joint steps between training steps
    updates_per_train: int = 1  # gradient steps of each training step
    warmup: int = 128  # transitions in a buffer before it is trained on
    buffer_size: int = 50_000  # replay transitions kept per network
    replay_flush: int = 32  # transitions are staged and written to the buffer in blocks of this many
    target_update: str = "hard"  # the target networks: hard (copied every target_period steps) or soft (tau)
    target_period: int = 100  # training steps between hard target updates
    tau: float = 0.01  # soft target update rate
    prelearn_episodes: int | None = None  # neural prelearning episodes of Q_k; None = params.prelearn.episodes (thesis: 10,000)
    prelearn_train_every: int = 16  # single-agent steps between training steps in prelearning
    prelearn_mode: str = "dqn"  # dqn: Q_k by DQN at the prelearning epsilon (thesis); fit: regressed on the tabular prelearned Q
    prelearn_engine: str = "compiled"  # prelearn_mode dqn: compiled (numba, docs/neural.md "Prelearning") or torch (the serial engine)
    fit_steps: int = 20_000  # prelearn_mode fit: at most this many Adam steps per Q_k (batches of 512 states), fewer once its greedy actions match the table's
    fit_lr: float = 0.01  # prelearn_mode fit: Adam step size
    wu_prelearned_share: float = 0.5  # wU: share of each Q_k minibatch drawn from its prelearning transitions, kept all run (0: none)
    lazy_cache_above: int = 1024  # torch prelearning: a value cache over more states is filled on demand; baselines: values saved up to this many inputs
    offset_td: float = 0.0  # step of the tabular update applied at once to a matched pair's offset (0: none; docs/neural.md "Online offsets")
    tie_tolerance: float = 0.0  # Q_k's greedy action: the lowest within this of the maximum (0: exact argmax; docs/neural.md "Ties")
    engine: str = "torch"  # the multi-agent training step (CQ family, baselines): torch, or compiled (numba; one-hot features on the CPU). Not typed: compiled where it covers the run, else torch (configs/backend/mlp.yaml)
    batch_trials: int | None = None  # trials trained together in one process (every method); None = all trials of the run
    device: str = "cpu"  # torch device of the networks
    num_threads: int = 0  # torch.set_num_threads when > 0
    deterministic: bool = True  # torch.use_deterministic_algorithms
    deep: DeepConfig = dataclasses.field(default_factory=DeepConfig)  # iql, vdn, qmix (backend.deep.*)

    #: defaults ``train.py --help`` shows instead of the field's own (one set by ``configs/backend/mlp.yaml``)
    SHOWN_DEFAULTS = {"engine": "compiled for the CQ family and the baselines (onehot, cpu), else torch"}

    def __post_init__(self):
        c = Checks(self, "backend.")
        c.choices((("features", FEATURES), ("activation", ACTIVATIONS), ("loss", LOSSES),
                   ("target_update", TARGET_UPDATES), ("aug_offset", OFFSETS), ("device", DEVICES),
                   ("prelearn_mode", PRELEARN_MODES), ("prelearn_engine", PRELEARN_ENGINES),
                   ("engine", ENGINES)))
        c.hidden()
        c.numbers(("lr", "wu_lr", "offset_lr"), hi=10.0)
        c.numbers(("tau",), hi=1.0)
        c.numbers(("fit_lr",), hi=10.0)
        c.numbers(("grad_clip",), hi=None, lo_open=False)
        c.ints(("batch_size", "train_every", "updates_per_train", "buffer_size", "target_period",
                "prelearn_train_every", "lazy_cache_above", "replay_flush", "fit_steps"))
        c.ints(("warmup", "num_threads"), lo=0)
        c.ints(("batch_trials",), optional=True, allowed="a positive integer or null (all trials of the run)")
        if self.device == "cuda" and not _cuda_available():
            raise ValueError("backend.device is cuda but torch sees no CUDA device; allowed here: cpu")
        c.ints(("prelearn_episodes",), lo=0, optional=True)
        c.numbers(("wu_prelearned_share",), hi=1.0, lo_open=False)
        c.numbers(("tie_tolerance",), hi=None, lo_open=False)
        c.numbers(("offset_td",), hi=1.0, lo_open=False)
        c.flags(("zero_head", "deterministic"))
        c.buffer_holds_batch()
        if self.engine == "compiled":
            for name, covered in COMPILED_COVERS:
                if getattr(self, name) != covered:
                    raise ValueError(f"backend.engine=compiled runs backend.{name}={covered} only, not "
                                     f"backend.{name}={getattr(self, name)}; allowed with it: {covered} "
                                     f"(or backend.engine=torch)")
        object.__setattr__(self, "deep", DeepConfig.from_dict(self.deep))

    def prelearning_fields(self) -> tuple:
        """The settings neural prelearning depends on (its cache key): all but the multi-agent-phase ones.
        The torch engine's keys leave ``prelearn_engine`` out: they are those of the caches it wrote
        before the compiled engine came."""
        return tuple((f.name, getattr(self, f.name)) for f in dataclasses.fields(self) if f.name not in MULTI_AGENT_ONLY
                     and not (f.name == "prelearn_engine" and self.prelearn_engine == "torch"))

    @classmethod
    def from_dict(cls, d: dict) -> "MLPConfig":
        """Build from a mapping (e.g. the ``backend`` config group, whose ``name`` it skips), rejecting
        unknown keys in one line."""
        d = {k: v for k, v in dict(d).items() if k != "name"}
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - fields)
        if unknown:
            raise ValueError(f"unknown backend option {unknown[0]!r}; allowed: {', '.join(sorted(fields))}")
        return cls(**d)


def _cuda_available() -> bool:
    import torch

    return torch.cuda.is_available()
