"""Scenario files (TOML, read with the standard library) -> frozen, validated dataclasses.

A scenario names everything a run needs: epoch, seed, duration, the spacecraft, its orbit,
the tracker (device profile, camera, timing, noise), the links to the flight computer, the
flight computer itself (the reference OBC or an external one) and a timeline of events.
Unknown keys and wrong types are errors naming the file, the key and what was expected.

Example (``scenarios/hold.toml``)::

    name = "hold"
    epoch_utc = "2026-03-20T12:00:00Z"
    seed = 1
    duration_s = 20.0

    [tracker]
    device = "sagitta"
    camera = "paper"

    [links]
    tracker = "pty://"

Several tracker heads replace ``[tracker]`` with ``[[trackers]]`` tables (``TrackerHead``): each
has a ``name``, its own ``link``, a mount ``body_from_sensor_xyzw`` (a unit quaternion) and
``position_m``, and any ``[tracker]`` key; the heads share one frame clock (same ``interval_s``,
``exposure_s``, ``latency_s``). Head 0 is ``Scenario.tracker``; ``Scenario.heads`` lists them
all (``scenarios/two-heads.toml``)::

    [[trackers]]
    name = "a"
    link = "tracker"
    device = "sagitta"

    [[trackers]]
    name = "b"
    link = "tracker_b"
    device = "st16"
    body_from_sensor_xyzw = [0.8660254, 0.0, 0.0, 0.5]
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

from scipy.spatial.transform import Rotation

from emulator.sensor.gyro import GyroErrorConfig

__all__ = [
    "FlightComputerConfig",
    "GyroConfig",
    "Scenario",
    "ScenarioError",
    "SpacecraftSpec",
    "TimelineEvent",
    "TrackerConfig",
    "TrackerHead",
    "load_scenario",
    "read_toml",
    "scenario_from_dict",
]

DEVICES = ("sagitta", "st16")
EVENTS = (
    "attitude_command", "sun_in_fov", "false_stars", "frame_drop", "corrupt_bytes",
    "delay_bytes", "baud_skew", "tracker_reboot",
)
LINK_EVENTS = ("corrupt_bytes", "delay_bytes", "baud_skew")

# Each event's parameters: name -> (kind, required, (low, high) or None). What they do:
# emulator/sim/timeline.py (frames) and firmware_bridge/timeline.py (bytes, the flight computer).
EVENT_PARAMS: dict[str, dict[str, tuple[str, bool, tuple[float, float] | None]]] = {
    "attitude_command": {"target_xyzw": ("quaternion", True, None), "controller": ("controller", False, None)},
    "sun_in_fov": {"duration_s": ("float", True, (1e-6, 1e6)), "head": ("head", False, None)},
    "false_stars": {"count": ("int", True, (1, 200)), "duration_s": ("float", True, (1e-6, 1e6)),
                    "mag_min": ("float", False, (-2.0, 12.0)), "mag_max": ("float", False, (-2.0, 12.0))},
    "frame_drop": {"count": ("int", True, (1, 1_000_000))},
    "corrupt_bytes": {"link": ("str", True, None), "count": ("int", False, (1, 1_000_000)),
                      "probability": ("float", False, (1e-9, 1.0)), "duration_s": ("float", False, (1e-6, 1e6))},
    "delay_bytes": {"link": ("str", True, None), "delay_s": ("float", True, (0.0, 60.0)),
                    "duration_s": ("float", False, (1e-6, 1e6))},
    "baud_skew": {"link": ("str", True, None), "percent": ("float", True, (-50.0, 100.0)),
                  "baud": ("int", False, (50, 10_000_000)), "duration_s": ("float", False, (1e-6, 1e6))},
    "tracker_reboot": {},
}
CONTROLLERS = ("hold", "slew", "detumble")


class ScenarioError(ValueError):
    """A scenario file or dictionary is invalid; the message names file, key and expectation."""


@dataclass(frozen=True)
class TrackerConfig:
    """The emulated tracker: protocol device, optics, timing and firmware settings."""

    device: str = "sagitta"
    camera: str = "paper"
    interval_s: float = 0.1
    exposure_s: float = 0.05
    latency_s: float = 0.02
    identifier: str = "fast"
    mag_limit: float = 6.0
    render_mag_limit: float = 6.5
    psf_sigma_px: float | None = None
    read_noise_e: float | None = None
    boot_time_s: float = 0.0
    aberration: bool = True
    occlusion: bool = True
    sensor: str = "tracker"
    # windowed TRACKING (issue 17; emulator.firmware.readout, TrackerSettings)
    windowed: bool = True
    search_interval: int = 10
    max_windows: int | None = None  # None: the camera preset's default (DEFAULT_MAX_WINDOWS)
    max_window_px: int = 96
    lost_after: int = 3

    def __post_init__(self) -> None:
        if self.device not in DEVICES:
            raise ValueError(f"tracker.device must be one of {DEVICES}, got {self.device!r}")
        for name in ("interval_s", "exposure_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 < value <= 10):
                raise ValueError(f"tracker.{name} must be in (0, 10] s, got {value!r}")
        if self.exposure_s > self.interval_s:
            raise ValueError(f"tracker.exposure_s ({self.exposure_s}) must not exceed interval_s ({self.interval_s})")
        if not (math.isfinite(self.latency_s) and 0 <= self.latency_s < self.interval_s):
            raise ValueError(f"tracker.latency_s must be in [0, interval_s), got {self.latency_s!r}")
        if not -2 <= self.mag_limit <= 9 or not -2 <= self.render_mag_limit <= 12:
            raise ValueError("tracker.mag_limit must be in [-2, 9] and render_mag_limit in [-2, 12]")
        for name, lo, hi, unit in (("search_interval", 0, 100000, " frames (0: never)"),
                                   ("max_windows", 1, 1000, ""), ("max_window_px", 16, 4096, " px"),
                                   ("lost_after", 1, 1000, " frames")):
            value = getattr(self, name)
            if value is None and name == "max_windows":
                continue
            if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
                raise ValueError(f"tracker.{name} must be an integer in [{lo}, {hi}]{unit}, got {value!r}")


DEFAULT_MOUNT_XYZW = (1.0, 0.0, 0.0, 0.0)
"""The spacecraft's default tracker mount (``emulator.world.config.default_sensors``): boresight -Z body."""
DEFAULT_POSITION_M = (0.0, 0.0, -0.3)


@dataclass(frozen=True)
class TrackerHead:
    """One tracker head (a ``[[trackers]]`` table): its name, link, mount and :class:`TrackerConfig`.

    ``name`` names the head's sensor frame on the spacecraft (``config.sensor``), its recording
    topics (``/heads/<name>/...`` for every head after the first) and the ``head`` of a timeline
    event; ``link`` is the ``[links]`` entry its protocol device speaks on (default: the name);
    ``body_from_sensor_xyzw`` is the mount (scipy sense, scalar last; ``None``: the spacecraft's
    default tracker mount), ``position_m`` the sensor's position in body axes.
    The old single ``[tracker]`` table is one head named ``tracker`` on the ``tracker`` link.
    """

    name: str = "tracker"
    link: str = "tracker"
    body_from_sensor_xyzw: tuple[float, ...] | None = None
    position_m: tuple[float, ...] = DEFAULT_POSITION_M
    config: TrackerConfig = field(default_factory=TrackerConfig)

    @property
    def mount_xyzw(self) -> tuple[float, ...]:
        """The mount ``body_from_sensor`` (x, y, z, w), the default one when none was given."""
        return DEFAULT_MOUNT_XYZW if self.body_from_sensor_xyzw is None else self.body_from_sensor_xyzw


@dataclass(frozen=True)
class SpacecraftSpec:
    """Scenario-level spacecraft parameters (converted to ``dynamics.SpacecraftConfig``)."""

    mass_kg: float = 100.0
    inertia_kg_m2: tuple[tuple[float, ...], ...] | None = None
    initial_attitude_xyzw: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0)
    initial_rate_deg_s: tuple[float, ...] = (0.0, 0.0, 0.0)
    wheels: int = 4
    gravity_gradient: bool = True
    timestep_s: float = 0.01
    tracker_body_from_sensor_xyzw: tuple[float, ...] | None = None


@dataclass(frozen=True)
class OrbitSpec:
    """Circular orbit by altitude and inclination, or a TLE."""

    altitude_km: float = 500.0
    inclination_deg: float = 97.4
    raan_deg: float = 0.0
    tle_line1: str | None = None
    tle_line2: str | None = None


@dataclass(frozen=True)
class FlightComputerConfig:
    """Who reads the tracker: the reference OBC (spawned) or an external one (the user's)."""

    kind: str = "reference"
    controller: str = "hold"
    target_xyzw: tuple[float, ...] | None = None
    reply_timeout_s: float = 5.0
    max_rate_deg_s: float | None = None   # the reference controller's slew-rate limit (default 1 deg/s)
    k_att: float | None = None            # its attitude gain, 1/s (default 0.3)
    inertia_scale: float = 1.0            # the reference OBC's inertia knowledge, a factor of the truth

    def __post_init__(self) -> None:
        if self.kind not in ("reference", "external", "none"):
            raise ValueError(f"flight_computer.kind must be 'reference', 'external' or 'none', got {self.kind!r}")
        if self.max_rate_deg_s is not None and not (math.isfinite(self.max_rate_deg_s) and
                                                    0 < self.max_rate_deg_s <= 30):
            raise ValueError(f"flight_computer.max_rate_deg_s must be in (0, 30] deg/s, got {self.max_rate_deg_s!r}")
        if not (math.isfinite(self.inertia_scale) and 0.5 <= self.inertia_scale <= 2.0):
            raise ValueError(f"flight_computer.inertia_scale must be in [0.5, 2], got {self.inertia_scale!r}")
        if self.k_att is not None and not (math.isfinite(self.k_att) and 0 < self.k_att <= 5):
            raise ValueError(f"flight_computer.k_att must be in (0, 5] 1/s, got {self.k_att!r}")


@dataclass(frozen=True)
class GyroConfig:
    """The emulated STIM210 (``[gyro]``): its link, its mount and every error-model parameter.

    ``gyro_from_body_xyzw`` is the mount as a unit quaternion (scipy sense, scalar last);
    ``errors`` holds :class:`emulator.sensor.gyro.GyroErrorConfig`, built from the table's other
    keys (same names and units). The device free-runs at 10 Hz: a serial port has no ExtTrig line.
    """

    link: str = "gyro"
    gyro_from_body_xyzw: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0)
    errors: GyroErrorConfig = field(default_factory=GyroErrorConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.link, str) or not self.link:
            raise ValueError(f"gyro.link must be a link name (string), got {self.link!r}")
        q = self.gyro_from_body_xyzw
        ok = isinstance(q, tuple) and len(q) == 4 and all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in q)
        if not ok or abs(math.sqrt(sum(v * v for v in q)) - 1.0) > 1e-6:
            raise ValueError(f"gyro.gyro_from_body_xyzw must be a rotation: a unit quaternion [x, y, z, w] "
                             f"(norm 1 within 1e-6), got {q!r}")

    def gyro_from_body(self) -> Rotation:
        """The mount as a scipy rotation (gyro axes from body axes)."""
        return Rotation.from_quat(self.gyro_from_body_xyzw)


@dataclass(frozen=True)
class TimelineEvent:
    """One timed event; ``params`` carries the event's own fields."""

    t_s: float
    event: str
    params: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.t_s) and self.t_s >= 0):
            raise ValueError(f"timeline event time t_s must be >= 0, got {self.t_s!r}")
        if self.event not in EVENTS:
            raise ValueError(f"timeline event must be one of {EVENTS}, got {self.event!r}")
        _check_params(self.event, self.params)

    @property
    def t_ns(self) -> int:
        """The event time in integer nanoseconds since the epoch."""
        return round(self.t_s * 1e9)

    def window_ns(self) -> tuple[int, int | None]:
        """``[start, end)`` of the event in ns; ``end`` is None without a ``duration_s``."""
        d = self.params.get("duration_s")
        return self.t_ns, None if d is None else self.t_ns + round(float(d) * 1e9)


def _check_params(event: str, params: dict) -> None:
    spec = EVENT_PARAMS[event]
    for key in params:
        if key not in spec:
            raise ValueError(f"{event}: unknown parameter {key!r}; expected one of {sorted(spec)}")
    for key, (kind, required, bounds) in spec.items():
        if key not in params:
            if required:
                raise ValueError(f"{event}: parameter {key!r} is required")
            continue
        value = params[key]
        if kind in ("float", "int"):
            ok = isinstance(value, int | float) and not isinstance(value, bool)
            if kind == "int":
                ok = ok and isinstance(value, int)
            if not ok or not math.isfinite(value) or not bounds[0] <= value <= bounds[1]:
                raise ValueError(f"{event}: {key} must be {'an integer' if kind == 'int' else 'a number'} in "
                                 f"[{bounds[0]}, {bounds[1]}], got {value!r}")
        elif kind in ("str", "head"):
            if not isinstance(value, str) or not value:
                what = "a link name" if kind == "str" else "a tracker head's name"
                raise ValueError(f"{event}: {key} must be {what} (string), got {value!r}")
        elif kind == "controller":
            if value not in CONTROLLERS:
                raise ValueError(f"{event}: {key} must be one of {CONTROLLERS}, got {value!r}")
        elif kind == "quaternion":
            ok = isinstance(value, list | tuple) and len(value) == 4 and all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value)
            if not ok or abs(math.sqrt(sum(v * v for v in value)) - 1.0) > 1e-6:
                raise ValueError(f"{event}: {key} must be a unit quaternion [x, y, z, w], got {value!r}")
    if event == "corrupt_bytes" and ("count" in params) == ("probability" in params):
        raise ValueError("corrupt_bytes: give exactly one of 'count' (frames with one flipped bit each) "
                         "or 'probability' (per byte)")
    if event == "false_stars" and params.get("mag_min", 3.0) > params.get("mag_max", 5.5):
        raise ValueError("false_stars: mag_min must not exceed mag_max")


@dataclass(frozen=True)
class Scenario:
    name: str
    epoch_utc: str = "2026-03-20T12:00:00Z"
    seed: int = 0
    duration_s: float = 10.0
    description: str = ""
    spacecraft: SpacecraftSpec = field(default_factory=SpacecraftSpec)
    orbit: OrbitSpec = field(default_factory=OrbitSpec)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    links: dict = field(default_factory=lambda: {"tracker": "pty://"})
    flight_computer: FlightComputerConfig = field(default_factory=FlightComputerConfig)
    timeline: tuple[TimelineEvent, ...] = ()
    gyro: GyroConfig | None = None
    trackers: tuple[TrackerHead, ...] = ()
    source: str = "<dict>"

    @property
    def heads(self) -> tuple[TrackerHead, ...]:
        """Every tracker head, head 0 first: ``trackers``, or the single ``[tracker]`` as one head."""
        if self.trackers:
            return self.trackers
        return (TrackerHead("tracker", "tracker", self.spacecraft.tracker_body_from_sensor_xyzw,
                            DEFAULT_POSITION_M, self.tracker),)

    def __post_init__(self) -> None:
        if self.trackers:
            object.__setattr__(self, "tracker", self.trackers[0].config)  # head 0 is ``tracker``
            _check_heads(self)
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"duration_s must be > 0, got {self.duration_s!r}")
        if not 0 <= self.seed < 2**63:
            raise ValueError(f"seed must be in [0, 2**63), got {self.seed!r}")
        names = [h.name for h in self.heads]
        for k, ev in enumerate(self.timeline):
            if "head" in ev.params and ev.params["head"] not in names:
                raise ValueError(f"timeline[{k}] {ev.event}: head {ev.params['head']!r} is not one of the "
                                 f"scenario's tracker heads {names}")
            link = ev.params.get("link")
            if ev.event in LINK_EVENTS and link not in self.links:
                raise ValueError(f"timeline[{k}] {ev.event}: link {link!r} is not one of the scenario's links "
                                 f"{sorted(self.links)}")
        if self.gyro is not None:
            if self.gyro.link not in self.links:
                raise ValueError(f"gyro.link {self.gyro.link!r} is not one of the scenario's links "
                                 f"{sorted(self.links)}; add it to [links]")
            if self.gyro.link in {h.link for h in self.heads} or self.gyro.link == "wheels" or (
                    self.gyro.link.startswith("wheel") and self.gyro.link[5:].isdigit()):
                raise ValueError(f"gyro.link {self.gyro.link!r} already carries another device; "
                                 "the gyro needs its own link (e.g. 'gyro')")

    def with_links(self, overrides: dict[str, str]) -> Scenario:
        """A copy with some link URLs replaced (``stemu run --link NAME=URL``)."""
        return dataclasses.replace(self, links={**self.links, **overrides})


def _is_wheel_link(name: str) -> bool:
    return name == "wheels" or (name.startswith("wheel") and name[5:].isdigit())


def _check_heads(scenario: Scenario) -> None:
    """The cross-checks of ``[[trackers]]``: one link each, one frame clock, no mount beside them."""
    if scenario.spacecraft.tracker_body_from_sensor_xyzw is not None:
        raise ValueError("spacecraft.tracker_body_from_sensor_xyzw mounts the single [tracker]; with "
                         "[[trackers]] give each head its own body_from_sensor_xyzw")
    first = scenario.trackers[0]
    seen: dict[str, int] = {}
    links: dict[str, int] = {}
    for k, head in enumerate(scenario.trackers):
        key = f"trackers[{k}]"
        if head.name in seen:
            raise ValueError(f"{key}.name {head.name!r} is already the name of trackers[{seen[head.name]}]; "
                             "every head needs its own name")
        seen[head.name] = k
        if head.link not in scenario.links:
            raise ValueError(f"{key}.link {head.link!r} is not one of the scenario's links "
                             f"{sorted(scenario.links)}; add it to [links]")
        if head.link in links:
            raise ValueError(f"{key}.link {head.link!r} already carries trackers[{links[head.link]}] "
                             f"({scenario.trackers[links[head.link]].name!r}); each head needs its own link")
        if _is_wheel_link(head.link):
            raise ValueError(f"{key}.link {head.link!r} is a wheel link; each head needs its own link")
        links[head.link] = k
        for attr in ("interval_s", "exposure_s", "latency_s"):
            if getattr(head.config, attr) != getattr(first.config, attr):
                raise ValueError(f"{key}.{attr} = {getattr(head.config, attr)!r} differs from trackers[0]'s "
                                 f"{getattr(first.config, attr)!r}: the heads share one frame clock")


_HEAD_OWN = ("name", "link", "body_from_sensor_xyzw", "position_m")


def _trackers(items: object, source: str) -> tuple[TrackerHead, ...]:
    """``[[trackers]]``: each table has the head's own keys and any :class:`TrackerConfig` key."""
    if not isinstance(items, list) or not items:
        raise ScenarioError(f"{source}: trackers must be a non-empty array of tables [[trackers]]")
    heads = []
    for k, item in enumerate(items):
        key = f"trackers[{k}]"
        if not isinstance(item, dict):
            raise ScenarioError(f"{source}: {key} must be a table, got {item!r}")
        name = item.get("name")
        if not isinstance(name, str) or not name or not name.replace("_", "").isalnum() or not name.isascii():
            raise ScenarioError(f"{source}: {key}.name must be a name of letters, digits and '_' "
                                f"(e.g. \"head_a\"), got {name!r}")
        own = {k2: v for k2, v in item.items() if k2 in _HEAD_OWN}
        rest = {k2: v for k2, v in item.items() if k2 not in _HEAD_OWN}
        if "sensor" in rest:
            raise ScenarioError(f"{source}: {key}.sensor is not a key of a head: its sensor frame is its name")
        hints = typing.get_type_hints(TrackerHead)
        kwargs = {k2: _coerce(v, hints[k2], source, f"{key}.{k2}") for k2, v in own.items()}
        kwargs.setdefault("link", name)
        if not isinstance(kwargs["link"], str) or not kwargs["link"]:
            raise ScenarioError(f"{source}: {key}.link must be a link name, got {kwargs['link']!r}")
        q = kwargs.get("body_from_sensor_xyzw")
        if q is not None and (len(q) != 4 or not all(math.isfinite(v) for v in q)
                              or abs(math.sqrt(sum(v * v for v in q)) - 1.0) > 1e-6):
            raise ScenarioError(f"{source}: {key}.body_from_sensor_xyzw must be a rotation: a unit quaternion "
                                f"[x, y, z, w] (norm 1 within 1e-6), got {list(q)!r}")
        pos = kwargs.get("position_m", DEFAULT_POSITION_M)
        if len(pos) != 3 or not all(math.isfinite(v) for v in pos):
            raise ScenarioError(f"{source}: {key}.position_m must be [x, y, z] in metres, got {list(pos)!r}")
        fields_ = _check_fields(TrackerConfig, rest, source, key + ".", skip={"sensor"})
        try:
            kwargs["config"] = TrackerConfig(**fields_, sensor=name)
        except (TypeError, ValueError) as exc:
            raise ScenarioError(f"{source}: {str(exc).replace('tracker.', key + '.')}") from exc
        heads.append(TrackerHead(**kwargs))
    return tuple(heads)


_SECTIONS = {
    "spacecraft": SpacecraftSpec, "orbit": OrbitSpec, "tracker": TrackerConfig,
    "flight_computer": FlightComputerConfig,
}


def read_toml(path: Path, error: type[Exception], what: str) -> dict:
    """A TOML file as a dict (its ``name`` defaulting to the file stem); ``error`` names the file
    and says whether it is missing or not valid TOML."""
    try:
        with path.open("rb") as fobj:
            data = tomllib.load(fobj)
    except FileNotFoundError:
        raise error(f"{path}: no such {what} file") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from exc
    data.setdefault("name", path.stem)
    return data


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    path = Path(path)
    return scenario_from_dict(read_toml(path, ScenarioError, "scenario"), source=str(path))


def scenario_from_dict(data: dict, source: str = "<dict>") -> Scenario:
    """Validate a scenario given as nested dictionaries (the TOML structure)."""
    data = dict(data)
    kwargs: dict = {"source": source}
    for key, cls in _SECTIONS.items():
        if key in data:
            kwargs[key] = _build(cls, data.pop(key), source, key)
    if "links" in data:
        links = data.pop("links")
        if not isinstance(links, dict) or not all(isinstance(v, str) for v in links.values()):
            raise ScenarioError(f"{source}: [links] must map names to URL strings, got {links!r}")
        kwargs["links"] = dict(links)
    if "timeline" in data:
        kwargs["timeline"] = _timeline(data.pop("timeline"), source)
    if "gyro" in data:
        kwargs["gyro"] = _gyro(data.pop("gyro"), source)
    if "trackers" in data:
        if "tracker" in kwargs:
            raise ScenarioError(f"{source}: give either one [tracker] table or [[trackers]] heads, not both")
        kwargs["trackers"] = _trackers(data.pop("trackers"), source)
    kwargs.update(_check_fields(Scenario, data, source, "",
                                skip={"source", *_SECTIONS, "links", "timeline", "gyro", "trackers"}))
    try:
        return Scenario(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{source}: {exc}") from exc


_GYRO_OWN = ("link", "gyro_from_body_xyzw")


def _gyro(table: object, source: str) -> GyroConfig:
    """``[gyro]``: ``link``, ``gyro_from_body_xyzw`` and any :class:`GyroErrorConfig` field."""
    if not isinstance(table, dict):
        raise ScenarioError(f"{source}: [gyro] must be a table, got {type(table).__name__}")
    own = {k: v for k, v in table.items() if k in _GYRO_OWN}
    rest = {k: v for k, v in table.items() if k not in _GYRO_OWN}
    errors_known = {f.name for f in dataclasses.fields(GyroErrorConfig)}
    for key in rest:
        if key not in errors_known:
            raise ScenarioError(f"{source}: unknown key gyro.{key!r}; expected one of "
                                f"{sorted({*_GYRO_OWN, *errors_known})}")
    hints = typing.get_type_hints(GyroConfig)
    kwargs = {k: _coerce(v, hints[k], source, "gyro." + k) for k, v in own.items()}
    err_kwargs = {}
    for key, value in rest.items():
        # nested arrays (3-vectors, the 3x3 misalignment) stay lists: GyroErrorConfig checks shapes
        if isinstance(value, list):
            value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        elif isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"{source}: gyro.{key} must be a number or an array of numbers, got {value!r}")
        err_kwargs[key] = value
    try:
        kwargs["errors"] = GyroErrorConfig(**err_kwargs)
        return GyroConfig(**kwargs)
    except (TypeError, ValueError) as exc:
        msg = str(exc)
        if msg.startswith("gyro ") and not msg.startswith("gyro."):
            msg = "gyro." + msg[5:]
        raise ScenarioError(f"{source}: [gyro] {msg}") from exc


def _timeline(items: object, source: str) -> tuple[TimelineEvent, ...]:
    if not isinstance(items, list):
        raise ScenarioError(f"{source}: timeline must be an array of tables [[timeline]]")
    events = []
    for k, item in enumerate(items):
        if not isinstance(item, dict) or "t_s" not in item or "event" not in item:
            raise ScenarioError(f"{source}: timeline[{k}] needs keys t_s and event, got {item!r}")
        item = dict(item)
        t_s, event = item.pop("t_s"), item.pop("event")
        if not isinstance(t_s, int | float) or isinstance(t_s, bool):
            raise ScenarioError(f"{source}: timeline[{k}].t_s must be a number of seconds, got {t_s!r}")
        try:
            events.append(TimelineEvent(float(t_s), str(event), item))
        except ValueError as exc:
            raise ScenarioError(f"{source}: timeline[{k}]: {exc}") from exc
    return tuple(sorted(events, key=lambda e: e.t_s))


def _build(cls: type, table: object, source: str, section: str):
    if not isinstance(table, dict):
        raise ScenarioError(f"{source}: [{section}] must be a table, got {type(table).__name__}")
    kwargs = _check_fields(cls, table, source, section + ".")
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{source}: [{section}] {exc}") from exc


def _check_fields(cls: type, table: dict, source: str, prefix: str, skip: set | None = None) -> dict:
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)} - (skip or set())
    out = {}
    for key, value in table.items():
        if key not in known:
            raise ScenarioError(
                f"{source}: unknown key {prefix}{key!r}; expected one of {sorted(known)}"
            )
        out[key] = _coerce(value, hints[key], source, prefix + key)
    return out


def _coerce(value: object, hint: object, source: str, key: str) -> object:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return None
        return _coerce(value, args[0], source, key)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"{source}: {key} must be a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{source}: {key} must be an integer, got {value!r}")
        return value
    if hint is bool or hint is str:
        if not isinstance(value, hint):
            raise ScenarioError(f"{source}: {key} must be a {hint.__name__}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ScenarioError(f"{source}: {key} must be an array, got {value!r}")
        inner = typing.get_args(hint)[0]
        return tuple(_coerce(v, inner, source, f"{key}[{i}]") for i, v in enumerate(value))
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise ScenarioError(f"{source}: {key} must be a table, got {value!r}")
        return dict(value)
    return value
