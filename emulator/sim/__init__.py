"""One scenario, end to end, in simulation time: the world, the sensor and the firmware together.

Owns the scenario file format and its validation (``scenario``), the per-frame loop
(``loop.Simulation``: dynamics -> sky -> render -> tracker -> FrameResult; one ``heads.Head``
per tracker head) and the scenario
events applied to frames (``timeline``). It may import ``world``, ``sensor``, ``firmware``,
``emulator.frames`` and ``catalog``. It never sees bytes or links: ``firmware_bridge`` does that,
one layer up.
"""

from emulator.sim.heads import Head, HeadFrame
from emulator.sim.loop import FrameResult, Simulation, Truth, attitude_error_arcsec
from emulator.sim.scenario import (
    GyroConfig,
    Scenario,
    ScenarioError,
    TrackerConfig,
    TrackerHead,
    load_scenario,
    scenario_from_dict,
)

__all__ = [
    "FrameResult",
    "GyroConfig",
    "Head",
    "HeadFrame",
    "Scenario",
    "ScenarioError",
    "Simulation",
    "TrackerConfig",
    "TrackerHead",
    "Truth",
    "attitude_error_arcsec",
    "load_scenario",
    "scenario_from_dict",
]
