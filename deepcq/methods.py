"""The learning methods as data: a name-to-switches registry shared by the backends.

The CQ family is one learner with the four switches of docs/behaviour.md section 5; the baselines are
plain Q-learners that differ in what they condition on.  The deep family (IQL, VDN, QMIX: deep MARL
methods built from TorchRL's parts, docs/deep_baselines_methods.md) runs on the mlp backend only.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Method:
    """A learning method: its family and, for the CQ family, its switches."""

    name: str
    family: str  # "cq", "independent", "jsq", "jsaq" or "deep"
    greedy: bool = False  # G: greedy (not epsilon-greedy) on Q_k in unaugmented states
    pessimistic: bool = False  # P: bootstrap from Q_aug when the next pair is augmented
    break_deadlock: bool = False  # BD: augment on a two-step oscillation
    update_unaugmented: bool = False  # wU: Q-learning on Q_k in unaugmented states

    @property
    def prelearns(self) -> bool:
        return self.family == "cq"

    def switches(self) -> dict:
        return {"G": self.greedy, "P": self.pessimistic, "BD": self.break_deadlock, "wU": self.update_unaugmented}


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("independent", "independent"),
        Method("jsq", "jsq"),
        Method("jsaq", "jsaq"),
        Method("cq", "cq"),
        Method("gcq", "cq", greedy=True),
        Method("pcq", "cq", pessimistic=True),
        Method("gpcq", "cq", greedy=True, pessimistic=True),
        Method("gpcqbd", "cq", greedy=True, pessimistic=True, break_deadlock=True),
        Method("gpcqwu", "cq", greedy=True, pessimistic=True, update_unaugmented=True),
        Method("iql", "deep"),
        Method("vdn", "deep"),
        Method("qmix", "deep"),
    )
}
BASELINES = ("independent", "jsq", "jsaq")
CQ_FAMILY = ("cq", "gcq", "pcq", "gpcq", "gpcqbd", "gpcqwu")
#: the thesis's nine methods, which every backend runs (the tabular backend runs only these)
THESIS_METHODS = BASELINES + CQ_FAMILY
DEEP = ("iql", "vdn", "qmix")


def get_method(name: str) -> Method:
    """Look a method up by name, with a one-line error listing the allowed names."""
    try:
        return METHODS[str(name).lower()]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; allowed: {', '.join(METHODS)}") from None
