"""The planner's map of a simulated world (what a user would survey of real terrain)."""

from __future__ import annotations

from typing import Final

import numpy as np

from econav.controller.map_file import PLANNING_CLEARANCE_M, SurveyMap, clear_of
from econav.controller.terrain_map import TerrainMap
from econav.firmware_sim.rover import PIONEER_3AT, RoverParams
from econav.firmware_sim.world import World
from econav.firmware_sim.worldgen import drivable_mask

CLEARANCE_M: Final = PLANNING_CLEARANCE_M
"""Margin beyond the rover's footprint radius by which obstacles are grown on the map [m]
(:data:`econav.controller.map_file.PLANNING_CLEARANCE_M`)."""


def terrain_map(
    world: World, rover: RoverParams = PIONEER_3AT, clearance_m: float = CLEARANCE_M
) -> TerrainMap:
    """``world``'s heights, where ``rover`` may drive (grade within its rating, clear of obstacles
    and of the map's edge grown by its radius plus ``clearance_m``) and its rolling resistance."""
    inside = clear_of(np.zeros(world.heights.shape, np.bool_), world.resolution, rover.radius + clearance_m)
    return TerrainMap(
        heights=world.heights,
        drivable=drivable_mask(world, rover, clearance_m) & inside,
        resolution=world.resolution,
        x_min=world.x_min,
        y_min=world.y_min,
        rolling_resistance=world.rolling_resistance,
    )


def survey(world: World) -> SurveyMap:
    """``world`` as a map file holds it: heights, the grid points inside obstacles (not grown),
    origin, resolution and rolling resistance (``econav map``)."""
    return SurveyMap(
        heights=world.heights,
        obstacles=world.obstacle_mask(),
        x_min=world.x_min,
        y_min=world.y_min,
        resolution=world.resolution,
        rolling_resistance=world.rolling_resistance,
    )
