"""Procedural, seeded worlds after the paper's Fig. 4.

* ``desert``: long sand dunes elongated across a wind direction, few obstacles (shrubs, rocks).
* ``forest``: rolling hills, densely planted tree trunks.
* ``rocky``: undulating ground with short-wavelength roughness and many boulders.
* ``hills`` (not in the paper, :data:`PAPER_KINDS` lists its three): 50 m x 50 m of gentle
  long-wavelength relief with a broad Gaussian massif (sigma 11 m, its peak 40 times the
  relief's standard deviation) within 2 m of the centre, between the start near one corner and
  the goal near the opposite one, and a handful of boulders. The relief is about 5-6 m and the
  grades stay within the rover's rating almost everywhere, so the straight route climbs some
  4-5 m over the massif while a longer one around it climbs less: the world where energy-aware
  routing pays.

The paper's worlds are 20 m x 20 m; every world is on a 0.1 m grid. Heights are scaled so that
a chosen percentile of the grade hits a per-kind target, which sets the slope distribution the
kinds differ by. A world is accepted only when its start and goal are joined by ground the rover
can drive (grade <= its rated maximum, clear of inflated obstacles); otherwise the generator
draws again from a seed derived from the requested one, so every seed yields a usable world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from econav.firmware_sim.rover import PIONEER_3AT, RoverParams
from econav.firmware_sim.world import Obstacle, World

KINDS: Final[tuple[str, ...]] = ("desert", "forest", "rocky", "hills")
"""Every world kind; a kind's index here is part of its random seed, so new kinds go last."""
PAPER_KINDS: Final[tuple[str, ...]] = ("desert", "forest", "rocky")
"""The three kinds of the paper's Fig. 4."""
DEFAULT_SEED: Final[int] = 0
RESOLUTION: Final[float] = 0.1
"""Heightfield grid spacing [m]."""
KEEP_OUT: Final[float] = 1.2
"""No obstacle centre within this distance of the start or the goal [m]."""
EDGE_MARGIN: Final[float] = 0.6
"""No obstacle centre within this distance of the world edge [m]."""
MAX_ATTEMPTS: Final[int] = 20


@dataclass(frozen=True)
class KindSpec:
    """How one kind of world is generated."""

    start: tuple[float, float]
    """Default start (x, y) [m]."""
    goal: tuple[float, float]
    """Default goal (x, y) [m]."""
    relief_wavelength: float
    """Dominant wavelength of the large-scale relief [m]."""
    relief_anisotropy: float
    """Stretch of the relief along the wind direction (1 = isotropic)."""
    rough_wavelength: float
    """Wavelength of the small-scale roughness [m]."""
    rough_share: float
    """Standard deviation of the roughness relative to the relief [-]."""
    grade_target: float
    """Grade reached at the ``grade_percentile`` of the grid after scaling [-]."""
    grade_percentile: float
    n_obstacles: int
    obstacle_radius: tuple[float, float]
    """Uniform range of obstacle radii [m]."""
    obstacle_height: float
    """Cylinder height [m] (ignored for spheres)."""
    obstacle_shape: str
    min_gap: float
    """Smallest free distance between two obstacle footprints [m]."""
    rolling_resistance: float
    """Coefficient of rolling resistance of the ground [-], from J. Y. Wong, *Theory of Ground
    Vehicles* (4th ed., Wiley 2008), Table 1.2 (pneumatic tyres): rolled gravel 0.02, unpaved
    road 0.05, field 0.1-0.35."""
    size: float = 20.0
    """World edge length [m]; the world is square and centred on the origin."""
    massif_share: float = 0.0
    """Peak of the central Gaussian massif relative to the relief's standard deviation [-]
    (0 = no massif)."""
    massif_sigma: float = 0.0
    """Standard deviation of the massif's Gaussian profile [m]."""
    massif_offset: float = 0.0
    """The massif's centre is drawn uniformly within this distance of the world centre, per axis [m]."""


SPECS: Final[dict[str, KindSpec]] = {
    "desert": KindSpec(
        start=(-7.5, -3.0),
        goal=(7.0, 1.0),
        relief_wavelength=10.0,
        relief_anisotropy=3.0,
        rough_wavelength=1.5,
        rough_share=0.05,
        grade_target=0.30,
        grade_percentile=99.0,
        n_obstacles=8,
        obstacle_radius=(0.2, 0.45),
        obstacle_height=0.8,
        obstacle_shape="cylinder",
        min_gap=1.5,
        rolling_resistance=0.10,  # Wong Table 1.2: field, low end: wind-packed sand
    ),
    "forest": KindSpec(
        start=(-6.0, -6.5),
        goal=(5.0, 4.0),
        relief_wavelength=8.0,
        relief_anisotropy=1.0,
        rough_wavelength=1.0,
        rough_share=0.05,
        grade_target=0.25,
        grade_percentile=99.0,
        n_obstacles=70,
        obstacle_radius=(0.10, 0.22),
        obstacle_height=3.0,
        obstacle_shape="cylinder",
        min_gap=0.9,
        rolling_resistance=0.05,  # Wong Table 1.2: unpaved road: firm forest floor
    ),
    "rocky": KindSpec(
        start=(-7.0, 5.0),
        goal=(6.0, -2.5),
        relief_wavelength=6.0,
        relief_anisotropy=1.0,
        rough_wavelength=0.6,
        rough_share=0.12,
        grade_target=0.40,
        grade_percentile=97.0,
        n_obstacles=25,
        obstacle_radius=(0.25, 0.6),
        obstacle_height=0.0,
        obstacle_shape="sphere",
        min_gap=1.0,
        rolling_resistance=0.02,  # Wong Table 1.2: rolled gravel
    ),
    "hills": KindSpec(
        start=(-20.0, -15.0),
        goal=(20.0, 15.0),
        relief_wavelength=40.0,
        relief_anisotropy=1.0,
        rough_wavelength=4.0,
        rough_share=0.02,
        grade_target=0.30,
        grade_percentile=99.0,
        n_obstacles=6,
        obstacle_radius=(0.25, 0.5),
        obstacle_height=0.0,
        obstacle_shape="sphere",
        min_gap=1.5,
        rolling_resistance=0.05,  # Wong Table 1.2: unpaved road: firm grassland
        size=50.0,
        massif_share=40.0,
        massif_sigma=11.0,
        massif_offset=2.0,
    ),
}


def smooth_noise(
    rng: np.random.Generator,
    shape: tuple[int, int],
    wavelength_cells: float,
    anisotropy: float = 1.0,
    angle: float = 0.0,
) -> NDArray[np.float64]:
    """Zero-mean, unit-std Gaussian random field with a dominant wavelength (spectral synthesis).

    White noise is filtered in the Fourier domain by a ring around 1/wavelength; with
    ``anisotropy`` > 1 features are stretched along the direction ``angle`` [rad].
    """
    white = rng.standard_normal(shape)
    fy = np.fft.fftfreq(shape[0])[:, None]
    fx = np.fft.fftfreq(shape[1])[None, :]
    c, s = math.cos(angle), math.sin(angle)
    along = fx * c + fy * s
    across = -fx * s + fy * c
    f = np.hypot(along * anisotropy, across)
    f0 = 1.0 / wavelength_cells
    spectrum = np.exp(-0.5 * ((f - f0) / (0.5 * f0)) ** 2)
    field = np.real(np.fft.ifft2(np.fft.fft2(white) * spectrum))
    field -= field.mean()
    std = field.std()
    return field / std if std > 0 else field


def _heights(spec: KindSpec, rng: np.random.Generator, n: int) -> NDArray[np.float64]:
    wind = rng.uniform(0.0, math.pi)
    relief = smooth_noise(rng, (n, n), spec.relief_wavelength / RESOLUTION, spec.relief_anisotropy, wind)
    rough = smooth_noise(rng, (n, n), spec.rough_wavelength / RESOLUTION)
    h = relief + spec.rough_share * rough
    if spec.massif_share > 0:
        h += spec.massif_share * _massif(spec, rng, n)
    gy, gx = np.gradient(h, RESOLUTION)
    grade = np.percentile(np.hypot(gx, gy), spec.grade_percentile)
    h *= spec.grade_target / grade
    above_lowest: NDArray[np.float64] = h - h.min()
    return above_lowest


def _massif(spec: KindSpec, rng: np.random.Generator, n: int) -> NDArray[np.float64]:
    """Unit-peak Gaussian hill, exp(-r^2 / (2 sigma^2)), centred at a seeded offset from the origin."""
    cx, cy = rng.uniform(-spec.massif_offset, spec.massif_offset, size=2)
    coords = -spec.size / 2 + np.arange(n) * RESOLUTION
    r2 = (coords[None, :] - cx) ** 2 + (coords[:, None] - cy) ** 2
    hill: NDArray[np.float64] = np.exp(-0.5 * r2 / spec.massif_sigma**2)
    return hill


def _obstacles(spec: KindSpec, rng: np.random.Generator) -> tuple[Obstacle, ...]:
    half = spec.size / 2 - EDGE_MARGIN
    placed: list[Obstacle] = []
    tries = 0
    while len(placed) < spec.n_obstacles and tries < 200 * spec.n_obstacles:
        tries += 1
        x, y = rng.uniform(-half, half, size=2)
        r = float(rng.uniform(*spec.obstacle_radius))
        if math.dist((x, y), spec.start) < KEEP_OUT + r or math.dist((x, y), spec.goal) < KEEP_OUT + r:
            continue
        if any(math.dist((x, y), (o.x, o.y)) < o.radius + r + spec.min_gap for o in placed):
            continue
        height = 2 * r if spec.obstacle_shape == "sphere" else spec.obstacle_height
        placed.append(Obstacle(float(x), float(y), r, height, spec.obstacle_shape))  # type: ignore[arg-type]
    return tuple(placed)


def drivable_mask(
    world: World, rover: RoverParams = PIONEER_3AT, clearance_m: float = 0.0
) -> NDArray[np.bool_]:
    """Grid points the rover may occupy: grade within its rating, clear of obstacles grown by its
    footprint radius plus ``clearance_m`` [m]."""
    return (world.grade() <= rover.max_grade) & ~world.obstacle_mask(inflate=rover.radius + clearance_m)


def start_goal_connected(world: World, rover: RoverParams = PIONEER_3AT) -> bool:
    """Whether the start and goal lie in one 4-connected component of drivable ground."""
    labels, _ = ndimage.label(drivable_mask(world, rover))
    ids = []
    for x, y in (world.start, world.goal):
        i = round((x - world.x_min) / world.resolution)
        j = round((y - world.y_min) / world.resolution)
        ids.append(labels[j, i])
    return bool(ids[0] != 0 and ids[0] == ids[1])


def make_world(kind: str, seed: int | None = None, rover: RoverParams = PIONEER_3AT) -> World:
    """Generate the world of ``kind`` for ``seed`` (None = the kind's default world).

    Raises:
        ValueError: unknown kind, or a negative seed.
        RuntimeError: no drivable start-goal route in MAX_ATTEMPTS draws (not seen in practice).
    """
    if kind not in SPECS:
        raise ValueError(f"unknown world {kind!r}; choose one of {', '.join(KINDS)}")
    seed = DEFAULT_SEED if seed is None else int(seed)
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    spec = SPECS[kind]
    n = round(spec.size / RESOLUTION) + 1
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng([seed, KINDS.index(kind), attempt])
        world = World(
            kind=kind,
            seed=seed,
            heights=_heights(spec, rng, n),
            resolution=RESOLUTION,
            x_min=-spec.size / 2,
            y_min=-spec.size / 2,
            obstacles=_obstacles(spec, rng),
            start=spec.start,
            goal=spec.goal,
            rolling_resistance=spec.rolling_resistance,
        )
        if start_goal_connected(world, rover):
            return world
    raise RuntimeError(f"no drivable route in {MAX_ATTEMPTS} draws of world {kind!r} seed {seed}")
