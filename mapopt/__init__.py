"""mapopt: multi-MAP 3D trajectory planning beside a macro base station.

The shared model of the network (channel, association, rates), the UE
scenario and the multi-agent environment. See ``docs/model.md``.
"""

from mapopt.config import (
    PRESETS,
    CityConfig,
    LinkConfig,
    MAPRadioConfig,
    MBSConfig,
    MobilityConfig,
    ObservationConfig,
    RewardConfig,
    ScenarioConfig,
    TrafficConfig,
)
from mapopt.snapshot import SnapshotResult, evaluate_snapshot

__all__ = [
    "PRESETS",
    "CityConfig",
    "LinkConfig",
    "MAPRadioConfig",
    "MBSConfig",
    "MobilityConfig",
    "ObservationConfig",
    "RewardConfig",
    "ScenarioConfig",
    "SnapshotResult",
    "TrafficConfig",
    "evaluate_snapshot",
]

__version__ = "0.1.0"

# registers "mapopt/MultiMAP-v0" with gymnasium, so gymnasium.make finds it after import mapopt
from mapopt import env as env  # noqa: E402
