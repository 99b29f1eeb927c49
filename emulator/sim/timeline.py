"""The scenario timeline, simulation side: what the camera and the tracker firmware suffer.

:class:`FrameTimeline` turns a scenario's ``[[timeline]]`` events into per-frame effects that
:class:`emulator.sim.loop.Simulation` applies in ``step_frame``. A frame is hit by an event when
its mid-exposure time ``t_k`` is inside the event's window ``[t_s, t_s + duration_s)``; a
point event hits the first frame with ``t_k >= t_s``.

* ``sun_in_fov`` (``duration_s``, optional ``head``): the frames are blinded by the Sun (the
  tracker reports ``sun_in_fov``, as ``Simulation.forced_blinding`` does) and rendered washed
  out: the renderer gets the frame's bright-body status with the Sun marked inside the exclusion
  cone, which floods the detector with stray light. With ``head`` (a tracker head's name) only
  that head is blinded; without, every head is (a gyro-only coast).
* ``false_stars`` (``count``, ``duration_s``, optional ``mag_min``/``mag_max``, default 3.0 and
  5.5): ``count`` star-like point sources (debris, glints) rendered with the stars, through the
  same PSF, smear and noise, at positions and magnitudes drawn once per burst from a generator
  seeded by ``(scenario seed, event index)`` and fixed in the image for the burst.
  ``false_stars`` and ``tracker_reboot`` hit head 0 only.
* ``frame_drop`` (``count``, every head): the next ``count`` frames are exposed (dynamics and render advance
  as usual, so later frames see the same noise) but the firmware never gets them: no
  ``TrackerOutput`` (``FrameResult.output`` is ``None``), no telemetry.
* ``tracker_reboot``: ``Tracker.reboot(t_k)`` before the frame is processed (back to BOOT for
  ``tracker.boot_time_s``, attitude forgotten). The protocol device's power cycle is
  ``firmware_bridge``'s part (``firmware_bridge/timeline.py``).

Events for the flight computer and the links (``attitude_command``, ``corrupt_bytes``,
``delay_bytes``, ``baud_skew``) are not frame effects; ``firmware_bridge/timeline.py`` applies them.
Every effect is reported to the listeners as ``(name, t_ns, fields)``, the shape of
``emulator.app.recording.Recorder.on_event``. Nothing here reads a clock or unseeded randomness.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from emulator.sim.scenario import TimelineEvent

__all__ = ["FRAME_EVENTS", "FrameEffects", "FrameTimeline", "false_star_field"]

FRAME_EVENTS = ("sun_in_fov", "false_stars", "frame_drop", "tracker_reboot")
EventListener = Callable[[str, int, dict], None]
_FALSE_STAR_STREAM = 0x5EED_F5


@dataclass(frozen=True)
class FrameEffects:
    """What the timeline does to one frame."""

    sun: bool = False
    drop: bool = False
    reboot: bool = False
    false_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    false_mag: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sun_heads: tuple[str, ...] | None = None
    """With ``sun``: the heads blinded (``sun_in_fov`` events with a ``head``), ``None``: every head."""

    def sun_on(self, head: str) -> bool:
        """Whether the Sun blinds tracker head ``head`` in this frame."""
        return self.sun and (self.sun_heads is None or head in self.sun_heads)

    @property
    def any(self) -> bool:
        return self.sun or self.drop or self.reboot or len(self.false_mag) > 0


def false_star_field(seed: int, index: int, count: int, width: int, height: int,
                     mag_min: float = 3.0, mag_max: float = 5.5) -> tuple[np.ndarray, np.ndarray]:
    """Pixel positions (count, 2) and magnitudes of burst ``index``: 8 px clear of the edges."""
    rng = np.random.default_rng([seed, _FALSE_STAR_STREAM, index])
    margin = min(8.0, width / 4, height / 4)
    xy = np.column_stack([rng.uniform(margin, width - 1 - margin, count),
                          rng.uniform(margin, height - 1 - margin, count)])
    mag = rng.uniform(mag_min, mag_max, count)
    return xy, mag


class FrameTimeline:
    """The frame events of one scenario, consumed in time order."""

    def __init__(self, events: tuple[TimelineEvent, ...], seed: int, width: int, height: int) -> None:
        self.seed = seed
        self.width, self.height = width, height
        self._events = [(k, ev) for k, ev in enumerate(events) if ev.event in FRAME_EVENTS]
        self._started: set[int] = set()
        self._ended: set[int] = set()
        self._drops_left = 0
        self._bursts: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.listeners: list[EventListener] = []

    def __bool__(self) -> bool:
        return bool(self._events)

    def _emit(self, name: str, t_ns: int, fields: dict) -> None:
        for listener in self.listeners:
            listener(name, t_ns, fields)

    def effects(self, t_ns: int, frame_index: int) -> FrameEffects:
        """The effects on the frame exposed around ``t_ns`` (call once per frame, in order)."""
        sun = reboot = False
        sun_heads: list[str] | None = []
        xy_parts, mag_parts = [], []
        for k, ev in self._events:
            start, end = ev.window_ns()
            if t_ns < start:
                continue
            first = k not in self._started
            inside = end is None or t_ns < end
            if first:
                self._started.add(k)
                fields = {"t_s": ev.t_s, "frame_index": frame_index, **ev.params}
                if ev.event == "false_stars":
                    p = ev.params
                    self._bursts[k] = false_star_field(self.seed, k, int(p["count"]), self.width, self.height,
                                                       p.get("mag_min", 3.0), p.get("mag_max", 5.5))
                    fields["xy_px"] = self._bursts[k][0].round(2).tolist()
                    fields["mag"] = self._bursts[k][1].round(2).tolist()
                self._emit(ev.event, t_ns, fields)
                if ev.event == "frame_drop":
                    self._drops_left += int(ev.params["count"])
                elif ev.event == "tracker_reboot":
                    reboot = True
            if end is not None and not inside:
                if k not in self._ended and k in self._started:
                    self._ended.add(k)
                    if not first:
                        self._emit(f"{ev.event}_end", t_ns, {"t_s": ev.t_s, "frame_index": frame_index})
                continue
            if ev.event == "sun_in_fov" and inside:
                sun = True
                head = ev.params.get("head")
                sun_heads = None if head is None or sun_heads is None else [*sun_heads, head]
            elif ev.event == "false_stars" and inside:
                xy_parts.append(self._bursts[k][0])
                mag_parts.append(self._bursts[k][1])
        drop = self._drops_left > 0
        if drop:
            self._drops_left -= 1
            self._emit("frame_dropped", t_ns, {"frame_index": frame_index})
        heads = None if sun_heads is None else tuple(sun_heads)
        if xy_parts:
            return FrameEffects(sun, drop, reboot, np.concatenate(xy_parts), np.concatenate(mag_parts), heads)
        return FrameEffects(sun, drop, reboot, sun_heads=heads)
