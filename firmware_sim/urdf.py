"""The Pioneer 3-AT URDF, written from :class:`RoverParams` (one source for every dimension)."""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

from econav.firmware_sim.rover import PIONEER_3AT, RoverParams

WHEEL_LINKS = ("wheel_fl", "wheel_fr", "wheel_rl", "wheel_rr")
"""Wheel link names, in the action table's order (FL, FR, RL, RR)."""


def _box_inertia(m: float, x: float, y: float, z: float) -> str:
    return (
        f'<inertia ixx="{m * (y * y + z * z) / 12:.6f}" iyy="{m * (x * x + z * z) / 12:.6f}" '
        f'izz="{m * (x * x + y * y) / 12:.6f}" ixy="0" ixz="0" iyz="0"/>'
    )


def _wheel_inertia(m: float, r: float, w: float) -> str:
    # cylinder about its own axis (here the link's y axis after the visual/collision rotation)
    i_axis = m * r * r / 2
    i_other = m * (3 * r * r + w * w) / 12
    return f'<inertia ixx="{i_other:.6f}" iyy="{i_axis:.6f}" izz="{i_other:.6f}" ixy="0" ixz="0" iyz="0"/>'


def pioneer_urdf(p: RoverParams = PIONEER_3AT) -> str:
    """URDF text of a 4-wheel skid-steer Pioneer 3-AT: a chassis box and four driven wheels.

    Wheels look like cylinders but collide as spheres of the wheel radius: a sphere touches the
    heightfield's triangles at one point, which PyBullet resolves 3.3x faster than a cylinder
    (19,000 vs 5,800 physics steps/s measured here) with the same speed, climbing and
    skid-steer turning within a few per cent.
    """
    lx, ly, lz = p.chassis_length, p.chassis_width, p.chassis_height
    box = f'<box size="{lx} {ly} {lz}"/>'
    cyl = f'<cylinder radius="{p.wheel_radius}" length="{p.wheel_width}"/>'
    parts = [
        '<?xml version="1.0"?>',
        '<robot name="pioneer3at">',
        '  <link name="base_link">',
        f'    <inertial><origin xyz="0 0 0"/><mass value="{p.chassis_mass}"/>'
        f"{_box_inertia(p.chassis_mass, lx, ly, lz)}</inertial>",
        f"    <visual><geometry>{box}</geometry></visual>",
        f"    <collision><geometry>{box}</geometry></collision>",
        "  </link>",
    ]
    z = -p.axle_to_chassis_centre
    for name, sx, sy in zip(WHEEL_LINKS, (1, 1, -1, -1), (1, -1, 1, -1), strict=True):
        x, y = sx * p.wheelbase / 2, sy * p.track / 2
        parts += [
            f'  <link name="{name}">',
            f'    <inertial><origin xyz="0 0 0"/><mass value="{p.wheel_mass}"/>'
            f"{_wheel_inertia(p.wheel_mass, p.wheel_radius, p.wheel_width)}</inertial>",
            f'    <visual><origin rpy="1.5707963 0 0"/><geometry>{cyl}</geometry></visual>',
            f'    <collision><geometry><sphere radius="{p.wheel_radius}"/></geometry></collision>',
            "  </link>",
            f'  <joint name="{name}_joint" type="continuous">',
            f'    <parent link="base_link"/><child link="{name}"/>',
            f'    <origin xyz="{x:.4f} {y:.4f} {z:.4f}"/><axis xyz="0 1 0"/>',
            "  </joint>",
        ]
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


def urdf_file(p: RoverParams = PIONEER_3AT, folder: Path | None = None) -> Path:
    """A file holding :func:`pioneer_urdf` of ``p``, written once per content.

    The name carries the text's hash (``pioneer3at-<sha256[:16]>.urdf`` in ``folder``, by default
    ``econav-urdf/`` in the temp directory), so every plant with the same parameters loads the
    same file and a killed process leaves nothing behind. Written to a temporary name and
    renamed, so a reader never sees half a file, whatever other processes do at the same time.
    The folder's name is no Python identifier: a folder named ``econav`` in the temp directory
    would shadow an editable install of econav for a program started there.
    """
    text = pioneer_urdf(p)
    folder = folder or Path(tempfile.gettempdir()) / "econav-urdf"
    path = folder / f"pioneer3at-{hashlib.sha256(text.encode()).hexdigest()[:16]}.urdf"
    if not path.is_file() or path.read_text() != text:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".pioneer3at-", suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    return path
