"""The planner's map of a simulated world (what a user would survey of real terrain)."""

from __future__ import annotations

from typing import Final

from econav.controller.terrain_map import TerrainMap
from econav.firmware_sim.rover import PIONEER_3AT, RoverParams
from econav.firmware_sim.world import World
from econav.firmware_sim.worldgen import drivable_mask

CLEARANCE_M: Final = 0.25
"""Margin beyond the rover's footprint radius by which obstacles are grown on the map [m]: a
tracker aiming 0.6-1.5 m ahead cuts corners, and routes that graze the bare inflated footprint
collided on the rocky world's boulders (oracle_drive --battery)."""


def terrain_map(
    world: World, rover: RoverParams = PIONEER_3AT, clearance_m: float = CLEARANCE_M
) -> TerrainMap:
    """``world``'s heights, where ``rover`` may drive (grade within its rating, clear of obstacles
    grown by its radius plus ``clearance_m``) and its rolling resistance."""
    return TerrainMap(
        heights=world.heights,
        drivable=drivable_mask(world, rover, clearance_m),
        resolution=world.resolution,
        x_min=world.x_min,
        y_min=world.y_min,
        rolling_resistance=world.rolling_resistance,
    )
