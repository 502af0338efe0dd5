"""Figures of the results page: mazes drawn with matplotlib, learning curves, paths, timing, RMSE."""

from __future__ import annotations

import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from deepcq.envs.game import Game  # noqa: E402

CAUSE_STYLE = {1: ("tab:red", "x", "augmented by collision"), 2: ("tab:blue", "o", "augmented by waiting"),
               3: ("tab:green", "s", "augmented to break a deadlock"), 0: ("tab:gray", ".", "augmented by hand")}
AGENT_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown")


def draw_maze(ax, game: Game, title: str = "") -> None:
    """Free cells, walls (thin walls included, read off ``nbr``), starts and goals."""
    h, w = game.free.shape
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.add_patch(plt.Rectangle((-0.5, -0.5), w, h, color="0.25"))
    for c, (r, col) in enumerate(game.cell_rc):
        ax.add_patch(plt.Rectangle((col - 0.5, r - 0.5), 1, 1, color="white"))
    segs = {0: ((-0.5, -0.5), (-0.5, 0.5)), 1: ((-0.5, 0.5), (0.5, 0.5)), 2: ((0.5, 0.5), (-0.5, 0.5)),
            3: ((-0.5, 0.5), (-0.5, -0.5))}
    for c, (r, col) in enumerate(game.cell_rc):
        for a, ((x0, x1), (y0, y1)) in segs.items():
            if game.nbr[c, a] == c:
                ax.plot([col + x0, col + x1], [r + y0, r + y1], color="black", lw=2)
    for k, start in enumerate(game.starts):
        r, col = game.cell_rc[start]
        ax.text(col, r, str(k + 1), ha="center", va="center", fontsize=9, color=AGENT_COLOURS[k % 5], weight="bold")
    for goal in set(int(g) for g in game.goals if g >= 0):
        r, col = game.cell_rc[goal]
        ax.text(col, r + 0.3, "G", ha="center", va="center", fontsize=7, color="black")
    if game.target >= 0:
        r, col = game.cell_rc[game.target]
        ax.text(col, r, "T", ha="center", va="center", fontsize=10, color="red", weight="bold")
    ax.set_title(title, fontsize=9)


def learning_curves(path: Path, curves: dict, title: str, min_steps: float | None = None, block: int = 100,
                    xs: dict | None = None, xlabel: str = "episode", ylabel: str | None = None, log: bool = True) -> None:
    """One line per method: mean steps per block of episodes, averaged over trials (log scale).

    A curve given as ``[trials, blocks]`` is drawn as its mean with a 10-90 percentile band over trials;
    ``xs`` gives a curve its own x values (e.g. joint steps), by default the block ends in episodes."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for name, curve in curves.items():
        curve = np.asarray(curve, dtype=float)
        x = xs[name] if xs and name in xs else (np.arange(curve.shape[-1]) + 1) * block
        if curve.ndim == 2:  # NaN: a trial with no value there (no episode finished in a bin); all-NaN: a gap
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                line = ax.plot(x, np.nanmean(curve, axis=0), label=name, lw=1.2)[0]
                if len(curve) > 1:
                    ax.fill_between(x, np.nanpercentile(curve, 10, axis=0), np.nanpercentile(curve, 90, axis=0),
                                    color=line.get_color(), alpha=0.2)
            continue
        ax.plot(x, curve, label=name, lw=1.2)
    if min_steps:
        ax.axhline(min_steps, color="black", ls=":", lw=1, label=f"minimum {min_steps}")
    if log:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel or f"mean steps per {block} episodes")
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def augmented_pairs(path: Path, game: Game, panels: dict) -> None:
    """Agent 1's augmented pairs on the maze: a marker at ``s_k`` by cause, a line to ``s_l``."""
    fig, axes = plt.subplots(1, len(panels), figsize=(3.4 * len(panels), 3.6))
    axes = np.atleast_1d(axes)
    for ax, (name, pairs) in zip(axes, panels.items()):
        mine = pairs[pairs[:, 0] == 0]
        draw_maze(ax, game, f"{name}: {len(mine)} augmented pairs of agent 1")
        seen = set()
        for _, sk, sl, cause, _ in mine:
            colour, marker, label = CAUSE_STYLE.get(int(cause), CAUSE_STYLE[0])
            (r, c), (rl, cl) = game.cell_rc[sk], game.cell_rc[sl]
            ax.plot([c, cl], [r, rl], color=colour, lw=0.6, alpha=0.5)
            ax.scatter([c], [r], color=colour, marker=marker, s=40, label=None if cause in seen else label, zorder=3)
            ax.scatter([cl], [rl], color=colour, marker=".", s=15, zorder=3)
            seen.add(cause)
        ax.legend(fontsize=6, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def greedy_paths(path: Path, game: Game, rollouts: dict) -> None:
    """Greedy paths: thin arrows where ``Q_k`` acted, thick where an augmented table did."""
    fig, axes = plt.subplots(1, len(rollouts), figsize=(3.4 * len(rollouts), 3.6))
    axes = np.atleast_1d(axes)
    for ax, (name, roll) in zip(axes, rollouts.items()):
        status = "finished" if roll.done else "not finished"
        draw_maze(ax, game, f"{name}: {roll.steps} steps ({status})")
        for k in range(game.n_agents):
            off = (k - (game.n_agents - 1) / 2) * 0.12
            for t in range(roll.steps):
                (r0, c0), (r1, c1) = roll.positions[t, k], roll.positions[t + 1, k]
                thick = bool(roll.used_aug[t, k])
                if (r0, c0) == (r1, c1):  # a wait (wall bump or blocked): a dot
                    ax.scatter([c0 + off], [r0 + off], s=30 if thick else 8, color=AGENT_COLOURS[k % 5], zorder=4)
                    continue
                ax.annotate("", xy=(c1 + off, r1 + off), xytext=(c0 + off, r0 + off),
                            arrowprops=dict(arrowstyle="-|>", color=AGENT_COLOURS[k % 5], lw=3.0 if thick else 0.9,
                                            mutation_scale=10 if thick else 7))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def bars(path: Path, values: dict, ylabel: str, title: str, reference: dict | None = None) -> None:
    fig, ax = plt.subplots(figsize=(6.4, 3.2))
    names = list(values)
    ax.bar(names, [values[n] for n in names], color="tab:blue", label="deepcq (this machine)")
    if reference:
        xs = [names.index(n) for n in reference if n in names]
        ax.scatter(xs, [reference[names[x]] for x in xs], color="tab:red", zorder=3, label="thesis")
    ax.set_ylabel(ylabel)
    ax.set_yscale("log")
    ax.set_title(title)
    ax.legend(fontsize=7)
    ax.tick_params(axis="x", labelrotation=30, labelsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def rmse_curves(path: Path, curves: dict, steps: dict, block: int) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    for eps, curve in curves.items():
        axes[0].plot((np.arange(len(curve)) + 1) * block, curve, label=f"epsilon {eps:.1f}", lw=1.2)
        axes[1].plot(steps[eps], curve, lw=1.2)
    axes[0].set_xlabel("prelearning episode")
    axes[1].set_xlabel("prelearning steps")
    axes[1].set_xscale("log")
    axes[0].set_ylabel("RMSE between Q and Q*")
    axes[0].set_yscale("log")
    fig.suptitle("Prelearning: RMSE between Q and Q* by epsilon (TunnelToGoal, agent 1)", fontsize=10)
    axes[0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
