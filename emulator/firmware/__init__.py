"""The star tracker's on-board software: image in, attitude and validity out.

The detector is ``emulator.firmware.detect.detect`` (the module keeps its name, so it is not
re-exported here).

Owns detection and centroiding (``detect``, its ``background`` model, the compiled
``psf_fit`` and ``detect_kernels``: labelling, peaks, fits and decision shared by both
detectors), star identification (``starid``: lost-in-space and tracking identifiers, the
shared verifier), attitude determination (``attitude``: Wahba, covariance) and the firmware's
modes, Sun/Earth/Moon exclusion and validity (``tracker``), the windowed readout of TRACKING
(``readout``: the plan; ``detect_windows``: detection in the windows only). A windowed TRACKING
frame runs as a few compiled calls (``window_kernels``, ``starid.tracking_kernel``,
``tracker_kernels``). It may import ``emulator.frames``,
``catalog`` and the optics model ``emulator.sensor.camera`` (the firmware's own calibration) and
``emulator.sensor.sky`` (aberration and body geometry); never the renderer or the world's truth.
"""

from emulator.firmware.attitude import AttitudeSolution, solve_wahba
from emulator.firmware.detect import Detections
from emulator.firmware.detect_windows import detect_windows, windows_detector
from emulator.firmware.readout import DEFAULT_MAX_WINDOWS, Readout, default_max_windows, merge_windows, plan_windows
from emulator.firmware.starid import Solution, make_identifier
from emulator.firmware.tracker import MODES, REASONS, Tracker, TrackerOutput, TrackerSettings

__all__ = [
    "DEFAULT_MAX_WINDOWS",
    "MODES",
    "REASONS",
    "AttitudeSolution",
    "Detections",
    "Readout",
    "Solution",
    "Tracker",
    "TrackerOutput",
    "TrackerSettings",
    "default_max_windows",
    "detect_windows",
    "make_identifier",
    "merge_windows",
    "plan_windows",
    "solve_wahba",
    "windows_detector",
]
