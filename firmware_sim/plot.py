"""Drawings of a world: height map, obstacles, start, goal and any routes (matplotlib, PNG)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from econav.firmware_sim.world import World


@dataclass(frozen=True)
class Overlay:
    """A route drawn over the terrain."""

    points: NDArray[np.float64]
    """(N, >=2) x, y [m]."""
    label: str
    color: str = "white"
    style: str = "-"
    energy: NDArray[np.float64] | None = None
    """Optional cumulative energy at each point [u]: the route is then coloured by it."""


def draw_world(
    world: World, out: str | Path, routes: Sequence[Overlay] = (), title: str | None = None, dpi: int = 110
) -> Path:
    """Write a PNG of ``world`` with ``routes`` to ``out``; returns the path written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    x0, x1, y0, y1 = world.bounds
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    im = ax.imshow(world.heights, origin="lower", extent=(x0, x1, y0, y1), cmap="terrain")
    levels = np.linspace(world.heights.min(), world.heights.max(), 12)
    ax.contour(
        world.heights, levels=levels, origin="lower", extent=(x0, x1, y0, y1), colors="k", linewidths=0.3
    )
    for ob in world.obstacles:
        ax.add_patch(Circle((ob.x, ob.y), ob.radius, facecolor="#5a3a1a", edgecolor="k", linewidth=0.5))
    for r in routes:
        if r.energy is None or len(r.points) < 2:
            ax.plot(r.points[:, 0], r.points[:, 1], r.style, color=r.color, linewidth=1.8, label=r.label)
            continue
        from matplotlib.collections import LineCollection

        segs = np.stack([r.points[:-1, :2], r.points[1:, :2]], axis=1)
        lc = LineCollection(list(segs), cmap="plasma", linewidths=2.6, label=r.label)
        lc.set_array(np.asarray(r.energy[1:], dtype=float))
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label=f"{r.label}: energy so far [u]", shrink=0.85, pad=0.01)
    ax.plot(*world.start, "o", color="lime", markeredgecolor="k", markersize=9, label="start")
    ax.plot(*world.goal, "*", color="red", markeredgecolor="k", markersize=14, label="goal")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or f"{world.kind} (seed {world.seed})")
    ax.legend(loc="upper left", fontsize=7, framealpha=0.8)
    fig.colorbar(im, ax=ax, label="height [m]", shrink=0.85)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out
