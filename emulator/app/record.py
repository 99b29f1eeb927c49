"""Recording a live session: :func:`record_session` is ``run_session`` with a recorder listening.

It is the ``stemu run --record FILE.mcap`` path: an :class:`emulator.app.recording.Recorder` on
every link and every frame, closed (its summary written) however the run ends.
"""

from __future__ import annotations

from pathlib import Path

from emulator.app import topics
from emulator.app.recording import Recorder

__all__ = ["ViewWriter", "record_session"]


class ViewWriter:
    """Writes the view channels (``emulator.app.topics``) of a run into a recording, as the live view
    publishes them: annotations, transforms, metrics, state, log, decoded link messages and counters,
    and (with ``images``) the JPEG preview every ``image_every`` frames."""

    def __init__(self, recorder: Recorder, scenario, *, images: bool = False, image_every: int | None = None,
                 realtime: bool = False) -> None:
        import time

        from emulator.app.view import FrameView, LinkView, default_image_every

        self._time = time
        self.recorder = recorder
        self.frame_view = FrameView(scenario)
        self.link_view = LinkView.for_scenario(scenario)
        self.images = images
        self.image_every = int(image_every or default_image_every(scenario.tracker.interval_s))
        self.realtime = realtime
        self._frames = 0

    def _write(self, messages, wall_ns: int) -> None:
        for topic, t_ns, body in messages:
            self.recorder.write(topic, t_ns, wall_ns, body, topics.schema_for(topic))

    def on_frame(self, result, t_out_ns: int | None) -> None:
        wall_ns = self._time.time_ns()
        k = self._frames
        self._frames += 1
        annotate = k % self.image_every == 0  # as live: the annotations go with the image frames
        if self.images and result.image is not None and annotate:
            t_ns = result.truth.t_ns
            self._write([(topics.PREVIEW_TOPIC, t_ns, self.frame_view.preview(result.image, t_ns))], wall_ns)
        self._write(self.frame_view.frame(result, t_out_ns, wall_ns, realtime=self.realtime, annotate=annotate),
                    wall_ns)
        self._write(self.link_view.stats(result.truth.t_ns), wall_ns)

    def on_bytes(self, link_name: str, direction: str, data: bytes, t_ns: int, wall_ns: int) -> None:
        self._write(self.link_view.on_bytes(link_name, direction, data, t_ns), wall_ns)

    def on_event(self, name: str, t_ns: int, fields: dict | None = None) -> None:
        self._write([self.frame_view.event(name, t_ns, fields)], self._time.time_ns())


# --- recording a session ---------------------------------------------------------------------

def record_session(scenario, path: str | Path, *, images: bool = False, pacing: str = "lockstep", **kwargs):
    """:func:`~emulator.app.session.run_session` with a recorder on every link and frame.

    With ``images`` every frame's image is recorded; ``full_image_every`` (N, a keyword of
    ``run_session``) makes a windowed TRACKING frame's image a full frame (rendered beside the
    windowed one, with the windows' pixels as the tracker read them) at least every N frames
    (default: the tracker's search interval; 0: windowed frames as read, zeros outside the windows).

    The recording is closed (its summary written) however the run ends, Ctrl-C included.
    Returns the session summary.
    """
    import dataclasses

    from emulator.app.session import run_session

    if kwargs.get("duration_s") is not None:
        scenario = dataclasses.replace(scenario, duration_s=kwargs.pop("duration_s"))
    if kwargs.get("links"):
        scenario = scenario.with_links(kwargs.pop("links"))
    kwargs.pop("links", None)
    kwargs.pop("duration_s", None)
    obc = kwargs.get("obc") or scenario.flight_computer.kind
    recorder = Recorder(path, scenario, images=images, metadata={"pacing": pacing, "obc": obc})
    view = ViewWriter(recorder, scenario, images=images, image_every=kwargs.pop("image_every", None),
                      realtime=pacing == "realtime")
    extra = [view, *(kwargs.pop("listeners", None) or [])]
    user_on_frame = kwargs.pop("on_frame", None)
    keep_images = bool(kwargs.pop("keep_images", False)) or images

    def on_frame(result, t_out_ns: int) -> None:
        if result.output is not None:  # a dropped frame is in /events ("frame_dropped"), not /truth
            recorder.on_frame(result, t_out_ns)
        view.on_frame(result, t_out_ns)
        if user_on_frame is not None:
            user_on_frame(result, t_out_ns)

    user_on_event = kwargs.pop("on_event", None)

    def on_event(name: str, t_ns: int, fields: dict) -> None:
        recorder.on_event(name, t_ns, fields)
        view.on_event(name, t_ns, fields)
        if user_on_event is not None:
            user_on_event(name, t_ns, fields)

    try:
        return run_session(scenario, None, pacing, listeners=[recorder, *extra], on_frame=on_frame,
                           on_event=on_event, keep_images=keep_images, **kwargs)
    finally:
        recorder.close()
