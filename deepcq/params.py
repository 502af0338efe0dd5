"""A run's settings, validated once with one-line errors: the learning parameters (docs/behaviour.md
4-5; :class:`Params`, :class:`Prelearn`) and the run's own (:class:`RunSettings`).  These dataclasses
define every top-level setting of a run config, its type and its default; the Hydra schema is derived
from them (:mod:`deepcq.runs.schema`)."""

from __future__ import annotations

import dataclasses

import numpy as np

#: rules for the partner an agent acts on when several augmented pairs match (docs/behaviour.md 5 step 2);
#: the position is the rule's code in the compiled loops (deepcq.tabular.kernels.RANDOM, ...)
PARTNERS = ("random", "nearest", "significant", "experienced")
#: escapes from the local minima wU's updates of ``Q_k`` can leave (:mod:`deepcq.tabular.escape`;
#: docs/behaviour.md 5, "Escape"): none (the thesis) or probe
ESCAPES = ("none", "probe")
#: the run settings of the escape (top-level keys of the run config, fields of :class:`Params`)
ESCAPE_KEYS = ("escape", "escape_after", "escape_probe", "escape_window")
#: what the detector compares with the single-agent game (docs/behaviour.md 5, "Detector"): the immediate
#: reward (the thesis) or the one-step return bootstrapped from the prelearned values
DETECTORS = ("reward", "return")
#: how prelearning decides its length: the thesis's fixed ``episodes``, or ``auto`` (stop once the tables
#: CQ uses have converged, :mod:`deepcq.tabular.convergence`; ``episodes`` is then the cap)
PRELEARN_STOPS = ("fixed", "auto")
#: fields of :class:`Prelearn` that only ``stop=auto`` reads (left out of the cache key under ``fixed``)
AUTO_FIELDS = ("stop", "check_every", "stable_checks")
#: what ``save_tables`` keeps of the learned tables in ``trials/*.npz``: every trial's, trial 0's, none
SAVE_TABLES = ("all", "first", "none")
#: bytes; JSQ/JSAQ refuse larger tables before allocating
DEFAULT_MEMORY_LIMIT = 4 * 2**30
#: seconds between a trial's mid-trial checkpoints (RunSettings.checkpoint_every)
DEFAULT_CHECKPOINT_EVERY = 60.0


@dataclasses.dataclass(frozen=True)
class Prelearn:
    """Single-agent phase: Q-learning with a high epsilon, recording expected rewards."""

    episodes: int = 10_000  # single-agent episodes of each agent (under stop=auto: the most it runs)
    epsilon: float = 0.8  # exploration, high so that every state-action's expected reward ER_k gets samples
    alpha: float = 0.1  # learning rate of the single-agent Q-updates
    gamma: float = 1.0  # discount factor of the single-agent phase
    per_trial: bool = False  # the thesis prelearns once per game and shares it over trials
    stop: str = "fixed"  # the thesis runs all ``episodes``; ``auto`` stops once converged, ``episodes`` the cap
    check_every: int = 100  # auto: episodes between convergence checks
    stable_checks: int = 5  # auto: checks the greedy policy must stay unchanged over
    settle: bool = False  # mazes: Q_k replayed over its tried moves until its values settle (deepcq.tabular.settle)
    window: int = 20  # rewards per state-action that ER_k averages: the run's detector window (Params.window)


@dataclasses.dataclass(frozen=True)
class Params:
    """Multi-agent phase parameters; ``episodes=None`` means the method's thesis budget."""

    episodes: int | None = None  # multi-agent episodes of a trial; None: the method's thesis budget (CQ family 10,000, baselines 20,000)
    epsilon: float = 0.1  # epsilon-greedy exploration of the multi-agent phase
    alpha: float = 0.1  # learning rate of the Q-updates
    gamma: float = 1.0  # discount factor
    window: int = 20  # rewards in each window the detector's t-tests compare (and that ER_k averages)
    p_th: float = 0.01  # a window differs significantly (interference) below this p-value
    partner: str = "random"  # the thesis draws the matched pair uniformly
    escape: str = "none"  # the thesis; probe: deepcq.tabular.escape (wU methods)
    escape_after: int = 500  # probe: the episode of the first probe (the gaps then double)
    escape_probe: int = 300  # probe: episodes without wU from the prelearned Q_k
    escape_window: int = 100  # probe: episodes compared before and after
    detector: str = "reward"  # the thesis; return: the one-step return against the prelearned values
    detector_effect: float = 0.5  # return: the least mean difference a window must show (half a move)
    detector_radius: int = 0  # mazes: only agents within this many moves take part in stage 2 and BD (0: all, the thesis)
    prelearn: Prelearn = dataclasses.field(default_factory=Prelearn)  # the single-agent phase (prelearn.*)

    def __post_init__(self):
        check_params(self)
        if self.prelearn.window != self.window:  # ER_k is estimated over the detector's window
            object.__setattr__(self, "prelearn", dataclasses.replace(self.prelearn, window=self.window))
        check_params(self.prelearn, "prelearn.")

    @property
    def partner_code(self) -> int:
        """The partner rule as the compiled loops take it."""
        return PARTNERS.index(self.partner)

    def budget(self, family: str) -> int:
        """Episodes of the multi-agent phase: baselines 20,000, the CQ family 10,000 (thesis)."""
        if self.episodes is not None:
            return self.episodes
        return 10_000 if family == "cq" else 20_000


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_int(prefix: str, name: str, value, lo: int, hi: int | None = None) -> int:
    """``value`` as an int in ``lo..hi`` (``hi`` None: no bound; numpy integers too), else the one line
    ``{prefix}{name} must be an integer in lo..hi, got value``: for checks of plain values, where
    :class:`Checks` checks a dataclass's fields."""
    if not (isinstance(value, (int, np.integer)) and not isinstance(value, bool)) or value < lo or (hi is not None and value > hi):
        allowed = f"an integer in {lo}..{hi}" if hi is not None else f"an integer >= {lo}"
        raise ValueError(f"{prefix}{name} must be {allowed}, got {value!r}")
    return int(value)


def check_number(prefix: str, name: str, value, lo: float, hi: float, lo_open: bool = False) -> float:
    """``value`` as a finite float in ``[lo, hi]`` (``lo_open``: ``(lo, hi]``), else one line as :func:`check_int`'s."""
    ok = isinstance(value, (int, float, np.floating)) and not isinstance(value, bool) and np.isfinite(value)
    if not ok or value < lo or value > hi or (lo_open and value == lo):
        raise ValueError(f"{prefix}{name} must be a number in {'(' if lo_open else '['}{lo}, {hi}], got {value!r}")
    return float(value)


class Checks:
    """One-line checks of a settings dataclass's fields (``RunSettings``, ``MLPConfig``, ``DeepConfig``): each failure is
    ``{prefix}{name} must be {allowed}, got {value!r}``."""

    def __init__(self, obj, prefix: str):
        self.obj, self.prefix = obj, prefix

    def fail(self, name: str, allowed: str):
        raise ValueError(f"{self.prefix}{name} must be {allowed}, got {getattr(self.obj, name)!r}")

    def choices(self, pairs) -> None:
        for name, allowed in pairs:
            if getattr(self.obj, name) not in allowed:
                self.fail(name, "one of " + ", ".join(allowed))

    def ints(self, names, lo: int = 1, optional: bool = False, allowed: str | None = None) -> None:
        """Integers >= ``lo`` (``optional``: or None)."""
        what = allowed or (("a positive integer" if lo == 1 else f"an integer >= {lo}") + (" or null" if optional else ""))
        for name in names:
            v = getattr(self.obj, name)
            if not (optional and v is None) and (not _is_int(v) or v < lo):
                self.fail(name, what)

    def numbers(self, names, hi: float | None, lo_open: bool = True) -> None:
        """Numbers in (0, hi] (``lo_open``) or [0, hi]; ``hi=None``: no upper bound."""
        if hi is None:
            what = "a number > 0" if lo_open else "a number >= 0"
        else:
            what = f"a number in {'(' if lo_open else '['}0, {hi:g}]"
        for name in names:
            v = getattr(self.obj, name)
            if (isinstance(v, bool) or not isinstance(v, (int, float))
                    or not ((v > 0 if lo_open else v >= 0) and (hi is None or v <= hi))):  # nan fails
                self.fail(name, what)

    def flags(self, names) -> None:
        for name in names:
            if not isinstance(getattr(self.obj, name), bool):
                self.fail(name, "true or false")

    def hidden(self) -> None:
        """``hidden``: a non-empty list of positive widths (one integer is one layer), stored as a tuple."""
        hidden = self.obj.hidden
        hidden = (hidden,) if _is_int(hidden) else hidden
        if not isinstance(hidden, (list, tuple)) or not hidden or not all(_is_int(h) and h > 0 for h in hidden):
            self.fail("hidden", "a non-empty list of positive integers")
        object.__setattr__(self.obj, "hidden", tuple(hidden))

    def buffer_holds_batch(self) -> None:
        b, m, p = self.obj.buffer_size, self.obj.batch_size, self.prefix
        if b < m:
            raise ValueError(f"{p}buffer_size ({b}) must be >= {p}batch_size ({m})")


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """The run's own settings (top-level keys of the run config beside :class:`Params`'s)."""

    seed: int = 0  # trial i uses seed + i
    trials: int = 50  # independent trials of the run, trial i seeded seed + i (the thesis: 50)
    max_steps: int = 10_000  # episode cap; capped episodes count as unfinished
    memory_limit: int = DEFAULT_MEMORY_LIMIT  # bytes; JSQ/JSAQ refuse larger tables before allocating
    resume: bool = False  # continue a run in the same directory, keeping finished trials
    overwrite: bool = False  # redo a run whose directory holds a finished run (or another configuration's results)
    verbose: bool = False  # print the whole summary (summary.json) at the end, not one line
    # seconds between mid-trial checkpoints (deepcq.checkpoint): a resumed run continues an interrupted
    # trial from its last one, bit for bit; 0: at every chunk/round boundary (tests); null: none kept
    checkpoint_every: float | None = DEFAULT_CHECKPOINT_EVERY
    progress: bool = True  # progress bar
    save_tables: str = "all"  # learned tables in trials/*.npz: all trials, first (trial 0 only) or none
    episodes_csv: bool = True  # write episodes.csv (per-episode records are in trials/*.npz either way)
    cache_dir: str | None = None  # prelearned tables cache; None: .cache/prelearn under the launch directory

    def __post_init__(self):
        c = Checks(self, "")
        c.ints(("seed",), lo=0)
        c.ints(("trials", "max_steps", "memory_limit"))
        c.flags(("resume", "overwrite", "verbose", "progress", "episodes_csv"))
        c.choices((("save_tables", SAVE_TABLES),))
        if self.cache_dir is not None and (not isinstance(self.cache_dir, str) or not self.cache_dir):
            c.fail("cache_dir", "a directory path or null")
        if self.checkpoint_every is not None:
            c.numbers(("checkpoint_every",), None, lo_open=False)

    @classmethod
    def of(cls, cfg: dict) -> "RunSettings":
        """The run settings a run config gives (the others at their defaults)."""
        return cls(**{f.name: cfg[f.name] for f in dataclasses.fields(cls) if f.name in cfg})


def check_params(p, prefix: str = "") -> None:
    """Raise ``ValueError`` naming the first bad value and what is allowed."""
    for name in ("epsilon", "alpha", "gamma"):
        value = getattr(p, name)
        if not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
            raise ValueError(f"{prefix}{name} must be in [0, 1], got {value!r}")
    episodes, optional = p.episodes, isinstance(p, Params)  # None: the method's thesis budget
    if (episodes is not None or not optional) and (not isinstance(episodes, int) or isinstance(episodes, bool)
                                                    or episodes < 1):
        raise ValueError(f"{prefix}episodes must be a positive integer{' or null' if optional else ''}, "
                         f"got {episodes!r}")
    if hasattr(p, "window") and (not isinstance(p.window, int) or p.window < 2):
        raise ValueError(f"window must be an integer >= 2, got {p.window!r}")
    if hasattr(p, "p_th") and not 0.0 < p.p_th < 1.0:
        raise ValueError(f"p_th must be in (0, 1), got {p.p_th!r}")
    if hasattr(p, "partner") and p.partner not in PARTNERS:
        raise ValueError(f"partner must be one of {', '.join(PARTNERS)}, got {p.partner!r}")
    if hasattr(p, "escape"):
        if p.escape not in ESCAPES:
            raise ValueError(f"escape must be one of {', '.join(ESCAPES)}, got {p.escape!r}")
        for name in ("escape_after", "escape_probe", "escape_window"):
            value = getattr(p, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < (2 if name == "escape_window" else 1):
                raise ValueError(f"{name} must be an integer >= {2 if name == 'escape_window' else 1}, got {value!r}")
    if hasattr(p, "detector"):
        if p.detector not in DETECTORS:
            raise ValueError(f"detector must be one of {', '.join(DETECTORS)}, got {p.detector!r}")
        r = p.detector_radius
        if isinstance(r, bool) or not isinstance(r, int) or r < 0:
            raise ValueError(f"detector_radius must be an integer >= 0 (0: every agent), got {r!r}")
        v = p.detector_effect
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0 or v == float("inf"):
            raise ValueError(f"detector_effect must be a finite number >= 0, got {v!r}")
    if hasattr(p, "stop"):
        if p.stop not in PRELEARN_STOPS:
            raise ValueError(f"{prefix}stop must be one of {', '.join(PRELEARN_STOPS)}, got {p.stop!r}")
        for name in ("check_every", "stable_checks"):
            value = getattr(p, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{prefix}{name} must be a positive integer, got {value!r}")
