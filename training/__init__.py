"""Offline training: Gymnasium envs over the PyBullet plant, the reward, the oracle planner.

Importing this package registers the envs ``econav/Desert-v0``, ``econav/Forest-v0`` and
``econav/Rocky-v0`` with Gymnasium.
"""

from __future__ import annotations

import gymnasium

ENV_IDS: dict[str, str] = {
    "desert": "econav/Desert-v0",
    "forest": "econav/Forest-v0",
    "rocky": "econav/Rocky-v0",
}

for _world, _env_id in ENV_IDS.items():
    if _env_id not in gymnasium.registry:
        gymnasium.register(
            id=_env_id,
            entry_point="econav.training.env:EconavEnv",
            kwargs={"world": _world},
            max_episode_steps=None,
        )
