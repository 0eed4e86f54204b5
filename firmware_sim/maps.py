"""The planner's map of a simulated world (what a user would survey of real terrain)."""

from __future__ import annotations

from econav.controller.terrain_map import TerrainMap
from econav.firmware_sim.rover import PIONEER_3AT, RoverParams
from econav.firmware_sim.world import World
from econav.firmware_sim.worldgen import drivable_mask


def terrain_map(world: World, rover: RoverParams = PIONEER_3AT) -> TerrainMap:
    """``world``'s heights, its drivable grid points for ``rover`` and its rolling resistance."""
    return TerrainMap(
        heights=world.heights,
        drivable=drivable_mask(world, rover),
        resolution=world.resolution,
        x_min=world.x_min,
        y_min=world.y_min,
        rolling_resistance=world.rolling_resistance,
    )
