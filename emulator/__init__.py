"""The emulated world and the tracker's firmware.

Subpackages and modules, in the order a frame flows through them: ``dynamics`` (MuJoCo
spacecraft, orbit, ephemeris), ``sky`` (stars in view, bright bodies), ``camera`` (optics),
``render`` (detector image; ``noise``, its background field drawn ahead; ``render_kernels``,
its compiled passes), ``detect`` (centroids; its ``background`` model and the
compiled ``psf_fit`` Gaussian fit), ``starid``
(identification), ``attitude`` (Wahba), ``tracker`` (firmware modes and validity), ``loop``
(one frame end to end), ``scenario`` (scenario files), ``recording`` (MCAP), ``report`` and
``campaign``.
"""

from emulator.camera import Camera
from emulator.frames import canonical_xyzw, rotation_from_xyzw, wxyz_from_xyzw, xyzw_from_rotation, xyzw_from_wxyz
from emulator.loop import FrameResult, Simulation, Truth, attitude_error_arcsec
from emulator.scenario import Scenario, ScenarioError, TrackerConfig, load_scenario, scenario_from_dict
from emulator.tracker import Tracker, TrackerOutput, TrackerSettings

__all__ = [
    "Camera",
    "FrameResult",
    "Scenario",
    "ScenarioError",
    "Simulation",
    "Tracker",
    "TrackerConfig",
    "TrackerOutput",
    "TrackerSettings",
    "Truth",
    "attitude_error_arcsec",
    "canonical_xyzw",
    "load_scenario",
    "rotation_from_xyzw",
    "scenario_from_dict",
    "wxyz_from_xyzw",
    "xyzw_from_rotation",
    "xyzw_from_wxyz",
]
