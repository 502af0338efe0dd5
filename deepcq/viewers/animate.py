"""A rollout as an animation: the maze, each agent and its goal, and at every step which agents
acted from an augmented table and on whose state (``python -m deepcq.evaluate RUN --gif F.gif``)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib import animation  # noqa: E402

from deepcq.envs.game import Game  # noqa: E402
from deepcq.viewers.figures import AGENT_COLOURS, draw_maze  # noqa: E402


def writer_for(path: Path, fps: int):
    """Pillow for ``.gif``, ffmpeg for ``.mp4``; a one-line ``ValueError`` when it is not installed."""
    kind = "pillow" if path.suffix.lower() == ".gif" else "ffmpeg" if path.suffix.lower() == ".mp4" else None
    if kind is None:
        raise ValueError(f"{path}: the animation must be a .gif or an .mp4 file")
    if not animation.writers.is_available(kind):
        raise ValueError(f"cannot write {path}: matplotlib's {kind} writer is not available"
                         + (" (install ffmpeg)" if kind == "ffmpeg" else ""))
    return animation.writers[kind](fps=fps)


def save_rollout(path: Path, game: Game, rollout, title: str, fps: int = 3) -> int:
    """Write ``rollout`` (a :class:`deepcq.viewers.evaluate.Rollout`) as an animation of ``steps + 1`` frames;
    returns the number of frames. Agent ``k`` is a disc in its colour, its goal a ring of that colour;
    a disc drawn with a black edge acted from an augmented table at the step that led here."""
    path = Path(path)
    writer = writer_for(path, fps)
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = game.free.shape
    fig, ax = plt.subplots(figsize=(max(3.6, w * 0.45), max(2.6, h * 0.45) + 0.2 * (game.n_agents + 1)))
    draw_maze(ax, game)
    for k, goal in enumerate(game.goals):
        if goal >= 0:
            r, c = game.cell_rc[goal]
            ax.add_patch(plt.Circle((c, r), 0.36 + 0.05 * k, fill=False, lw=1.5,  # shared goals: nested rings
                                    color=AGENT_COLOURS[k % len(AGENT_COLOURS)]))
    discs = [plt.Circle((0, 0), 0.3, color=AGENT_COLOURS[k % len(AGENT_COLOURS)], zorder=3)
             for k in range(game.n_agents)]
    for disc in discs:
        ax.add_patch(disc)
    fig.subplots_adjust(bottom=0.06 + 0.05 * (game.n_agents + 1), top=0.9)
    caption = fig.text(0.02, 0.01, "", ha="left", va="bottom", fontsize=7, family="monospace")
    frames = len(rollout.positions)

    def draw(t: int):
        for k, disc in enumerate(discs):
            r, c = rollout.positions[t, k]  # (row, col)
            disc.center = (c, r)
            used = t > 0 and bool(rollout.used_aug[t - 1, k])
            disc.set_edgecolor("black" if used else AGENT_COLOURS[k % len(AGENT_COLOURS)])
            disc.set_linewidth(2.5 if used else 0.5)
        if t == 0:
            text = "start"
        else:
            parts = [f"{k + 1}: {rollout.move(t - 1, k)}" for k in range(game.n_agents)]
            text = f"step {t}\n" + "\n".join(parts)
        caption.set_text(text)
        ax.set_title(f"{title} - step {t} of {frames - 1}", fontsize=8)
        return [*discs, caption]

    anim = animation.FuncAnimation(fig, draw, frames=frames, blit=False)
    anim.save(str(path), writer=writer)
    plt.close(fig)
    return frames
