"""The paper's on-ramp merge environment in SUMO, registered as `pabal/OnRampMerge-v0`.

Importing this package is cheap and does not load SUMO: libsumo is imported when the first env
is constructed. Use it as `gymnasium.make("pabal/OnRampMerge-v0", density="dense")`.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from pabal.env.merge_env import OnRampMergeEnv
from pabal.env.network import RoadGeometry
from pabal.env.reward import Outcome, RewardWeights
from pabal.env.sim import SumoError
from pabal.env.traffic import DENSITY_PRESETS, FLEET, StartSpeed, VehicleType

ENV_ID = "pabal/OnRampMerge-v0"

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="pabal.env.merge_env:OnRampMergeEnv")

__all__ = [
    "DENSITY_PRESETS",
    "ENV_ID",
    "FLEET",
    "OnRampMergeEnv",
    "Outcome",
    "RewardWeights",
    "RoadGeometry",
    "StartSpeed",
    "SumoError",
    "VehicleType",
]
