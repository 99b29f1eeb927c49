"""The live view: a Foxglove WebSocket server (``foxglove-sdk``) fed by a running session.

``stemu run SCENARIO --live [HOST:PORT]`` starts a :class:`LiveServer` (default
``127.0.0.1:8765``) and hands it every frame, link chunk and timeline event of the run. It
publishes the run's channels (:func:`emulator.app.topics.run_topics`: the recorded ones and the
view ones) with the schemas and message bodies a recording has, so the Foxglove app shows a live
run and a recording the same way (``docs/foxglove-layout.json`` is the shipped layout).
``stemu replay serve REC --live`` plays a recording's messages to the same server
(:class:`LiveReplay`).

Publishing never blocks the frame loop: the session's callbacks only stamp the wall clock and
put the item on a bounded queue (dropped and counted when full); a worker thread builds the
messages and logs them to the SDK, which keeps a bounded backlog per viewer and drops the oldest
messages of a slow one. Messages are built only for channels someone subscribes to (the view
state, log lines and link counters are kept regardless). The image channels are decimated
(``image_every``: every Nth frame; by default about 2 images a second).

Safety: the server is unauthenticated, so a bind address that is not a loopback address is
refused unless ``allow_remote`` is set (``--live-allow-remote``). A port in use is one
:class:`LiveError` line naming it. A viewer that sends garbage or unknown operations is ignored
by the SDK (it answers with a status message); the first such message is logged once, the rest
are counted in :attr:`LiveServer.invalid_client_messages`.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import queue
import threading
import time
from pathlib import Path

from emulator.app import topics
from emulator.app.errors import EmulatorError
from emulator.app.recording import EVENT_TOPIC, IMAGE_TOPIC, OUTPUT_TOPIC, TRUTH_TOPIC, _as_dict, epoch_unix_ns
from emulator.app.view import FrameView, LinkView, default_image_every

__all__ = ["DEFAULT_ADDRESS", "LiveError", "LiveReplay", "LiveServer", "parse_address"]

log = logging.getLogger("firmware_bridge")

DEFAULT_ADDRESS = "127.0.0.1:8765"


class LiveError(EmulatorError):
    """The live view cannot start (bad address, port in use, remote bind not allowed)."""


def parse_address(text: str, allow_remote: bool = False) -> tuple[str, int]:
    """``HOST:PORT`` (or ``:PORT``, ``PORT``, ``[v6]:PORT``) -> (host, port), refusing non-loopback hosts
    unless ``allow_remote``."""
    text = (text or DEFAULT_ADDRESS).strip()
    if text.startswith("["):
        host, sep, port_text = text[1:].partition("]:")
    elif text.isdigit():
        host, sep, port_text = "127.0.0.1", ":", text
    else:
        host, sep, port_text = text.rpartition(":")
        host = host or "127.0.0.1"
    if not sep or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise LiveError(f"--live takes HOST:PORT (e.g. {DEFAULT_ADDRESS}, or :9000), got {text!r}")
    if not allow_remote and not _is_loopback(host):
        raise LiveError(f"--live {text}: {host} is not a loopback address. The live view is unauthenticated "
                        "(anyone who can reach the port sees the run), so it listens on 127.0.0.1 unless you "
                        "add --live-allow-remote to serve on another interface on purpose")
    return host, int(port_text)


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class _InvalidClientFilter(logging.Filter):
    """Lets the SDK's 'Invalid message' records through once (as one stemu line), counts the rest."""

    def __init__(self) -> None:
        super().__init__()
        self.count = 0

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        if "Invalid message" not in text:
            return True
        self.count += 1
        if self.count == 1:
            log.warning("live view: ignored a message a viewer sent that is not a Foxglove operation (%s); "
                        "further ones are ignored without a message", text)
        return False


_FILTER = _InvalidClientFilter()
logging.getLogger("foxglove.websocket.connected_client").addFilter(_FILTER)


def _start(host: str, port: int, name: str, backlog: int | None = None):
    """(context, server) of a fresh SDK server (``backlog``: messages queued per viewer, the SDK's
    default if None); a bind failure is one :class:`LiveError` line."""
    try:
        import foxglove
    except ImportError as exc:
        raise LiveError(f"--live needs the foxglove-sdk package (pip install foxglove-sdk): {exc}") from None

    if not _is_loopback(host):
        log.warning("live view: listening on %s:%d without authentication (--live-allow-remote): anyone who "
                    "can reach it sees the run", host, port)
    context = foxglove.Context()
    try:
        server = foxglove.start_server(name=name, host=host, port=port, context=context,
                                       **({} if backlog is None else {"message_backlog_size": backlog}))
    except RuntimeError as exc:
        text = str(exc)
        if "in use" in text:
            raise LiveError(f"--live: port {port} on {host} is already in use (another stemu or viewer "
                            f"server?); pick a free one with --live {host}:PORT") from None
        raise LiveError(f"--live: cannot listen on {host}:{port}: {text.removeprefix('FoxgloveError: ')}") from None
    return context, server


def _channel(context, topic: str, schema: tuple[str, bytes]):
    import foxglove

    name, data = schema
    return foxglove.Channel(topic, schema=foxglove.Schema(name=name, encoding="jsonschema", data=data),
                            message_encoding="json", context=context)


class LiveServer:
    """A Foxglove WebSocket server publishing one run; a frame, byte and event listener.

    Args:
        scenario: the run's (effective) scenario: its links, camera, sensor and epoch.
        address: ``HOST:PORT`` to listen on (port 0: any free port, see :attr:`port`).
        allow_remote: allow a non-loopback ``HOST``.
        image_every: publish the image channels every Nth frame (default: ~2 per second).
        realtime: the run is paced in real time (the metrics then carry the schedule lateness).
        queue_size: frames/chunks/events waiting for the worker before new ones are dropped.
        predicted: annotate predicted-but-missed navigation stars.
    """

    def __init__(self, scenario, address: str = DEFAULT_ADDRESS, *, allow_remote: bool = False,
                 image_every: int | None = None, realtime: bool = False, queue_size: int = 256,
                 predicted: bool = True, name: str | None = None) -> None:
        if image_every is not None and not 1 <= int(image_every) <= 100000:
            raise LiveError(f"--live-image-every must be a whole number of frames >= 1, got {image_every}")
        if not 1 <= queue_size <= 100000:
            raise ValueError(f"queue_size must be in [1, 100000], got {queue_size}")
        host, port = parse_address(address, allow_remote)
        self.scenario = scenario
        self.image_every = int(image_every or default_image_every(scenario.tracker.interval_s))
        self.realtime = realtime
        self._context, self._server = _start(host, port, name or f"stemu {scenario.name}")  # fails fast
        self.view = FrameView(scenario, predicted=predicted)
        self.links = LinkView.for_scenario(scenario)
        self.epoch_unix_ns = epoch_unix_ns(scenario.epoch_utc)
        self.topics = topics.run_topics(list(scenario.links))
        self.host, self.port = host, int(self._server.port)
        self._channels = {t: _channel(self._context, t, topics.schema_for(t)) for t in self.topics}
        self._queue: queue.Queue = queue.Queue(queue_size)
        self._frames = 0
        self.dropped = 0
        """Frames, chunks and events not published because the worker was behind."""
        self.published = 0
        self.errors = 0
        self.worker_cpu_ns = 0
        """CPU time the publishing thread used (building, encoding, handing to the SDK)."""
        self.callback_ns = 0
        """Wall time the frame loop spent in this listener's callbacks (stamping and queueing)."""
        self._closed = False
        self._thread = threading.Thread(target=self._work, name="stemu-live", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    @property
    def invalid_client_messages(self) -> int:
        """Messages viewers sent that were not Foxglove operations (this process, all servers)."""
        return _FILTER.count

    def describe(self) -> str:
        return (f"live view: {self.url} (Foxglove: open connection, Foxglove WebSocket; layout "
                f"docs/foxglove-layout.json), images every {self.image_every} frame(s)")

    # -- listener entry points (called on the frame loop: never block) -----------------------
    def on_frame(self, result, t_out_ns: int | None = None) -> None:
        start = time.perf_counter_ns()
        wall_ns = time.time_ns()
        k = self._frames
        self._frames += 1
        image = None
        annotate = k % self.image_every == 0  # the annotations go with the published images
        if result.image is not None and annotate and (
                self._channels[topics.PREVIEW_TOPIC].has_sinks() or self._channels[IMAGE_TOPIC].has_sinks()):
            image = result.image.copy()
        self._put(("frame", result, t_out_ns, wall_ns, image, annotate))
        self.callback_ns += time.perf_counter_ns() - start

    __call__ = on_frame

    def on_bytes(self, link_name: str, direction: str, data: bytes, t_ns: int, wall_ns: int) -> None:
        start = time.perf_counter_ns()
        self._put(("bytes", link_name, direction, bytes(data), t_ns, wall_ns))
        self.callback_ns += time.perf_counter_ns() - start

    def on_event(self, name: str, t_ns: int, fields: dict | None = None) -> None:
        self._put(("event", name, t_ns, dict(fields or {}), time.time_ns()))

    def _put(self, item: tuple) -> None:
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    # -- the worker -------------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            start = time.thread_time_ns()
            try:
                self._handle(item)
            except Exception as exc:  # noqa: BLE001 - the live view must never stop the run
                self.errors += 1
                if self.errors == 1:
                    log.warning("live view: could not publish a %s (%s: %s); the run goes on", item[0],
                                type(exc).__name__, exc)
            finally:
                self.worker_cpu_ns += time.thread_time_ns() - start

    def _handle(self, item: tuple) -> None:
        kind = item[0]
        if kind == "bytes":
            _, link_name, direction, data, t_ns, wall_ns = item
            self._publish(topics.link_topic(link_name, direction), t_ns, wall_ns, lambda: {
                "link": link_name, "direction": direction, "data": _b64(data)})
            for topic, t, body in self.links.on_bytes(link_name, direction, data, t_ns):
                self._publish(topic, t, wall_ns, lambda b=body: b)
            return
        if kind == "event":
            _, name, t_ns, fields, wall_ns = item
            self._publish(EVENT_TOPIC, t_ns, wall_ns, lambda: {"name": str(name), "fields": _jsonable(fields)})
            topic, t, body = self.view.event(name, t_ns, fields)
            self._publish(topic, t, wall_ns, lambda: body)
            return
        _, result, t_out_ns, wall_ns, image, annotate = item
        t_ns = result.truth.t_ns
        if result.output is not None:  # as recorded: a dropped frame is in /events and /tracker/state only
            self._publish(TRUTH_TOPIC, t_ns, wall_ns, lambda: _as_dict(result.truth))
            self._publish(OUTPUT_TOPIC, t_ns, wall_ns, lambda: {
                **_as_dict(result.output), **({"t_out_ns": int(t_out_ns)} if t_out_ns is not None else {})})
        if image is not None:
            self._publish(topics.PREVIEW_TOPIC, t_ns, wall_ns, lambda: self.view.preview(image, t_ns))
            self._publish(IMAGE_TOPIC, t_ns, wall_ns, lambda: _png_message(self.view, image, t_ns))
        for topic, t, body in self.view.frame(result, t_out_ns, wall_ns, realtime=self.realtime,
                                              dropped_live=self.dropped, want=self._wanted, annotate=annotate):
            self._publish(topic, t, wall_ns, lambda b=body: b)
        for topic, t, body in self.links.stats(t_ns):
            self._publish(topic, t, wall_ns, lambda b=body: b)

    def _wanted(self, topic: str) -> bool:
        channel = self._channels.get(topic)
        return channel is not None and channel.has_sinks()

    def _publish(self, topic: str, t_ns: int, wall_ns: int, body) -> None:
        channel = self._channels.get(topic)
        if channel is None:  # a link the scenario did not declare (e.g. a --link override)
            channel = self._channels[topic] = _channel(self._context, topic, topics.schema_for(topic))
        if not channel.has_sinks():
            return
        data = json.dumps({"t_ns": int(t_ns), "wall_ns": int(wall_ns), **body()}, separators=(",", ":"))
        channel.log(data.encode(), log_time=max(0, self.epoch_unix_ns + int(t_ns)))
        self.published += 1

    # -- closing -----------------------------------------------------------------------------
    def close(self, timeout_s: float = 5.0) -> None:
        """Publish what is queued (up to ``timeout_s``), then stop the server; idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._queue.put(None, timeout=timeout_s)
        except queue.Full:
            pass
        self._thread.join(timeout_s)
        self._server.stop()

    def summary(self) -> str:
        """One line: what was published and what it cost."""
        per = self.worker_cpu_ns / max(self._frames, 1) / 1e6
        return (f"live view: {self.published} messages published, {self.dropped} dropped (publisher behind); "
                f"publisher CPU {self.worker_cpu_ns / 1e9:.2f} s ({per:.1f} ms per frame), frame-loop callbacks "
                f"{self.callback_ns / 1e6:.1f} ms in all")

    def __enter__(self) -> LiveServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _b64(data: bytes) -> str:
    import base64

    return base64.b64encode(data).decode()


def _jsonable(value):
    from emulator.app.recording import _jsonable as conv

    return conv(value)


def _png_message(view: FrameView, image, t_ns: int) -> dict:
    """The recording's ``/tracker/image`` body (16-bit PNG when the detector is)."""
    import cv2
    import numpy as np

    ok, png = cv2.imencode(".png", np.ascontiguousarray(image))
    unix = view.epoch_unix_ns + int(t_ns)
    return {"timestamp": {"sec": unix // 1_000_000_000, "nsec": unix % 1_000_000_000}, "frame_id": view.sensor,
            "format": "png", "data": _b64(png.tobytes())}


class LiveReplay:
    """Plays a recording's messages (every channel, recorded schemas and bodies) to a live view.

    Messages go out at their recorded simulation times (``log_time``) from one start, ``speed``
    times faster than recorded, on a background thread (:meth:`start`, :meth:`wait`, :meth:`close`).
    ``backlog``: messages queued per viewer before the oldest are dropped (the SDK's default if None).
    """

    def __init__(self, path: str | Path, address: str = DEFAULT_ADDRESS, *, allow_remote: bool = False,
                 speed: float = 1.0, backlog: int | None = None) -> None:
        if not 0 < speed <= 1000:
            raise ValueError(f"speed must be in (0, 1000], got {speed}")
        host, port = parse_address(address, allow_remote)
        self.path = Path(path)
        self.speed = speed
        if not self.path.is_file():
            raise LiveError(f"{self.path}: no such recording")
        self._context, self._server = _start(host, port, f"stemu replay {self.path.name}", backlog)
        self.host, self.port = host, int(self._server.port)
        self._channels = self._advertise()
        self._stop = threading.Event()
        self.published = 0
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _advertise(self) -> dict[int, object]:
        """One foxglove channel per recorded channel, created before the first message is played
        (from the summary; a killed run's file, which has none, is scanned for its channel records)."""
        import foxglove
        from mcap.reader import make_reader
        from mcap.stream_reader import StreamReader

        from emulator.app.recording import _truncation_errors

        schemas, chans = {}, {}
        with self.path.open("rb") as fobj:
            try:
                summary = make_reader(fobj).get_summary()
            except _truncation_errors():
                summary = None
            if summary is not None:
                schemas, chans = dict(summary.schemas), dict(summary.channels)
            else:
                fobj.seek(0)
                try:
                    for record in StreamReader(fobj, validate_crcs=True).records:
                        kind = type(record).__name__
                        if kind == "Schema":
                            schemas[record.id] = record
                        elif kind == "Channel":
                            chans[record.id] = record
                except _truncation_errors():
                    pass
        out = {}
        for cid, ch in chans.items():
            sch = schemas.get(ch.schema_id)
            schema = foxglove.Schema(name=sch.name, encoding=sch.encoding, data=sch.data) if sch else None
            out[cid] = foxglove.Channel(ch.topic, schema=schema, message_encoding=ch.message_encoding,
                                        context=self._context)
        return out

    def run(self) -> int:
        """Play every recorded message at its recorded time; returns how many were published."""
        from mcap.stream_reader import StreamReader

        from emulator.app.recording import _truncation_errors

        t0 = wall0 = None
        with self.path.open("rb") as fobj:
            try:
                for record in StreamReader(fobj, validate_crcs=True).records:
                    if self._stop.is_set():
                        break
                    if type(record).__name__ != "Message" or record.channel_id not in self._channels:
                        continue
                    if t0 is None:
                        t0, wall0 = record.log_time, time.perf_counter_ns()
                    deadline = wall0 + int((record.log_time - t0) / self.speed)
                    while not self._stop.is_set() and time.perf_counter_ns() < deadline:
                        time.sleep(min(0.05, (deadline - time.perf_counter_ns()) / 1e9))
                    self._channels[record.channel_id].log(record.data, log_time=record.log_time)
                    self.published += 1
            except _truncation_errors():
                pass  # a killed run's recording: play up to its last intact chunk
        return self.published

    def wait_subscribed(self, timeout_s: float | None = None) -> bool:
        """Wait until some viewer has subscribed to every channel (so playing loses nothing);
        returns False if ``timeout_s`` passed first."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not all(ch.has_sinks() for ch in self._channels.values()):
            if deadline is not None and time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    def start(self) -> LiveReplay:
        self._thread = threading.Thread(target=self.run, name="stemu-live-replay", daemon=True)
        self._thread.start()
        return self

    def wait(self, timeout_s: float | None = None) -> bool:
        if self._thread is not None:
            self._thread.join(timeout_s)
            return not self._thread.is_alive()
        return True

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5.0)
        self._server.stop()

    def __enter__(self) -> LiveReplay:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
