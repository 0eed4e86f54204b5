"""A still of a recording's 3D scene: the channels of a telemetry.mcap decoded with the schemas
the file holds (as Foxglove's 3D panel reads them) and drawn with matplotlib, for a report or a
machine without Foxglove.

    python -m econav.viewer.snapshot RUN/telemetry.mcap OUT.png [--at SECONDS]

It draws /world/heights as the terrain, the obstacles, start and goal of /world/terrain, the
routes of /route/oracle, /route/planned and /route/driven, and the rover's box at its
/tf/estimated pose (and the /tf/truth ghost) at ``--at`` seconds of sim time (default: the end).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np


def read_scene(path: Path, at_s: float | None = None) -> dict[str, Any]:
    """The last message of each scene channel at or before ``at_s`` [s] (None: the end), decoded."""
    from mcap.reader import make_reader

    from econav.viewer.client import message_class

    wanted = ("/world/heights", "/world/terrain", "/route/oracle", "/route/planned", "/route/driven",
              "/tf/estimated", "/tf/truth")  # fmt: skip
    limit = None if at_s is None else round(at_s * 1e9)
    raw: dict[str, tuple[Any, bytes]] = {}
    with open(path, "rb") as f:
        for schema, channel, m in make_reader(f).iter_messages(topics=list(wanted), log_time_order=True):
            if limit is None or m.log_time <= limit:
                raw[channel.topic] = (schema, m.data)
    return {t: message_class(s.name, s.data).FromString(d) for t, (s, d) in raw.items()}


def draw(scene: dict[str, Any], out: Path, title: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(11, 8), dpi=110)
    ax = fig.add_subplot(projection="3d", computed_zorder=False)  # drawn in zorder: the terrain first
    grid = scene.get("/world/heights")
    if grid is not None:
        _terrain(ax, grid)
    terrain = scene.get("/world/terrain")
    if terrain is not None:
        for e in terrain.entities:
            for c in e.cylinders:
                _cylinder(ax, c)
            for t in e.texts:
                p = t.pose.position
                ax.text(p.x, p.y, p.z + 0.3, t.text, color="black", fontsize=11, weight="bold")
    for topic, colour, width in (("/route/oracle", "white", 2.0), ("/route/planned", "#00b8d4", 2.5),
                                 ("/route/driven", None, 2.5)):  # fmt: skip
        msg = scene.get(topic)
        for e in [] if msg is None else msg.entities:
            for line in e.lines:
                pts = np.array([(p.x, p.y, p.z) for p in line.points])
                if len(pts) > 1:
                    c = colour or (line.color.r, line.color.g, line.color.b)
                    ax.plot(pts[:, 0], pts[:, 1], pts[:, 2] + 0.03, color=c, lw=width, zorder=10)
            for cyl in e.cylinders:  # the obstacles the navigator marked
                _cylinder(ax, cyl)
    for topic, colour, alpha in (("/tf/truth", "white", 0.5), ("/tf/estimated", "#ff00ff", 1.0)):
        tf = scene.get(topic)
        if tf is not None:
            _rover(ax, tf, colour, alpha)
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_zlabel("z [m]")
    ax.view_init(elev=38, azim=-62)
    if grid is not None:
        ax.set_box_aspect((1, 1, 0.25))
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def _terrain(ax: Any, grid: Any) -> None:
    nx = grid.column_count
    h = np.frombuffer(grid.data, dtype="<f4").reshape(-1, nx).astype(float)
    ny = h.shape[0]
    res = grid.cell_size.x
    x0, y0 = grid.pose.position.x + res / 2, grid.pose.position.y + res / 2
    step = max(1, math.ceil(max(nx, ny) / 80))
    xs, ys = x0 + res * np.arange(0, nx, step), y0 + res * np.arange(0, ny, step)
    gx, gy = np.meshgrid(xs, ys)
    hh = h[::step, ::step]
    u = (hh - hh.min()) / max(float(np.ptp(hh)), 1e-9)
    lo, hi = np.array([0.86, 0.78, 0.55]), np.array([0.45, 0.33, 0.2])
    colours = lo + (hi - lo) * u[..., None]
    ax.plot_surface(gx, gy, hh, facecolors=colours, linewidth=0, antialiased=False, shade=True, zorder=1)


def _cylinder(ax: Any, c: Any) -> None:
    p, r, height = c.pose.position, c.size.x / 2, c.size.z
    a, z = np.meshgrid(np.linspace(0, 2 * math.pi, 24), np.array([p.z - height / 2, p.z + height / 2]))
    colour = (c.color.r, c.color.g, c.color.b)
    ax.plot_surface(p.x + r * np.cos(a), p.y + r * np.sin(a), z, color=colour, linewidth=0, zorder=5)


def _rover(ax: Any, tf: Any, colour: str, alpha: float) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # type: ignore[import-untyped]

    from econav.protocol.vehicle import VEHICLE
    from econav.viewer.scene import BODY_HEIGHT_M

    q = tf.rotation
    yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
    t = tf.translation
    L, W, H = VEHICLE.body_length, VEHICLE.body_width, BODY_HEIGHT_M  # noqa: N806 - the box's sides
    corners = np.array(
        [(sx * L / 2, sy * W / 2, sz * H) for sz in (0, 1) for sy in (-1, 1) for sx in (-1, 1)]
    )
    rot = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    v = corners @ rot.T + (t.x, t.y, t.z + 0.05)
    faces = [[v[i] for i in f] for f in ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4),
                                         (1, 3, 7, 5))]  # fmt: skip
    ax.add_collection3d(Poly3DCollection(faces, facecolor=colour, edgecolor="black", alpha=alpha, zorder=20))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m econav.viewer.snapshot", description=__doc__.split("\n\n")[0])
    p.add_argument("mcap", type=Path)
    p.add_argument("png", type=Path)
    p.add_argument("--at", type=float, metavar="SECONDS", help="sim time to draw (default: the end)")
    args = p.parse_args(argv)
    scene = read_scene(args.mcap, args.at)
    when = "the end" if args.at is None else f"t = {args.at:.1f} s"
    draw(scene, args.png, f"{args.mcap.name}: the recording's 3D scene at {when}")
    print(args.png)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
