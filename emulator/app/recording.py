"""Recordings: an MCAP writer that is a listener, and a reader that is an iterable.

:class:`Recorder` is handed everything a run produces and writes it to an MCAP file
(``mcap`` package, zstd-compressed chunks, JSON messages described by JSON Schemas, so the
file opens in standard robotics tools). It listens to frames (``on_frame``), raw link bytes
(``on_bytes``, the ``firmware_bridge`` spy-listener signature) and named events
(``on_event``). The channels and schemas are documented in ``docs/recording.md``:

    /truth                 stemu.Truth           mid-exposure truth of each frame
    /tracker/output        stemu.TrackerOutput   what the tracker firmware reported
    /tracker/image         foxglove.CompressedImage  PNG of the rendered frame (optional)
    /link/<name>/<rx|tx>   stemu.RawBytes        every byte, rx = flight computer -> emulator
    /events                stemu.Event           timeline events, faults, run notes
    /heads/<name>/output   stemu.TrackerOutput   every tracker head after the first (head 0 is /tracker/output)
    /heads/<name>/truth    stemu.HeadTruth       that head's truth: sensor_from_icrf, stars in view, blinding
    /heads/<name>/image    foxglove.CompressedImage  that head's frame (optional)

Every message carries the simulation time ``t_ns`` (since the scenario epoch) and the wall
clock ``wall_ns`` (Unix ns); the MCAP ``log_time`` is the scenario epoch plus ``t_ns`` and the
``publish_time`` is ``wall_ns``. The effective scenario (TOML text, including command-line
overrides) is an attachment ``scenario.toml`` and the seed is in the ``stemu.recording``
metadata record, so a recording can be re-run (``stemu replay verify``).

Crash safety: the recorder closes a chunk and flushes the file every ``flush_interval_s`` of
wall time (and whenever a chunk fills), so a run killed with SIGKILL leaves a file whose
complete chunks are readable. :class:`Recording` reads such a file up to its last intact chunk
and warns (:class:`RecordingTruncatedWarning`); a file that is not a stemu MCAP recording is a
:class:`RecordingError`.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import struct
import threading
import time
import tomllib
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from emulator.app.errors import EmulatorError
from emulator.firmware.tracker import TrackerOutput
from emulator.sim.loop import FrameResult, Truth
from emulator.sim.scenario import Scenario, ScenarioError, scenario_from_dict

__all__ = [
    "FORMAT_VERSION",
    "PROFILE",
    "RecordedMessage",
    "Recorder",
    "Recording",
    "RecordingError",
    "RecordingTruncatedWarning",
    "head_topic",
    "scenario_to_toml",
]

PROFILE = "stemu"
FORMAT_VERSION = "1"
TRUTH_TOPIC = "/truth"
OUTPUT_TOPIC = "/tracker/output"
IMAGE_TOPIC = "/tracker/image"
EVENT_TOPIC = "/events"
METADATA_NAME = "stemu.recording"
SCENARIO_ATTACHMENT = "scenario.toml"

_MAGIC = b"\x89MCAP0\r\n"


class RecordingError(EmulatorError):
    """A file that is not a (readable) stemu recording; the message names the file and why."""


class RecordingTruncatedWarning(UserWarning):
    """The recording ends without its summary (the run was killed); read up to the last chunk."""


HEAD_PARTS = ("output", "truth", "image")


def head_topic(head: str, part: str) -> str:
    """``/heads/<name>/<output|truth|image>``: a tracker head's channels (every head after the first;
    head 0 keeps ``/tracker/output``, ``/truth`` and ``/tracker/image``)."""
    if part not in HEAD_PARTS:
        raise ValueError(f"a head's channel is one of {HEAD_PARTS}, got {part!r}")
    return f"/heads/{head}/{part}"


def link_topic(link_name: str, direction: str) -> str:
    if direction not in ("rx", "tx"):
        raise ValueError(f"direction must be 'rx' or 'tx', got {direction!r}")
    return f"/link/{link_name}/{direction}"


# --- schemas ---------------------------------------------------------------------------------

def _object_schema(title: str, description: str, props: dict[str, dict]) -> bytes:
    schema = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title,
              "description": description, "type": "object", "properties": props}
    return json.dumps(schema, indent=1).encode()


_T = {"t_ns": {"type": "integer", "description": "simulation time since the scenario epoch, ns"},
      "wall_ns": {"type": "integer", "description": "wall clock when recorded, Unix ns"}}
_VEC = {"type": "array", "items": {"type": "number"}}


def _dataclass_props(cls: type, units: dict[str, str]) -> dict[str, dict]:
    props: dict[str, dict] = {}
    for f in dataclasses.fields(cls):
        text = str(f.type)
        if "tuple" in text:
            entry: dict = dict(_VEC) if "tuple[tuple" not in text else {"type": "array", "items": _VEC}
        elif "bool" in text:
            entry = {"type": "boolean"}
        elif text.startswith("int"):
            entry = {"type": "integer"}
        elif "float" in text:
            entry = {"type": "number"}
        else:
            entry = {"type": ["string", "null"]} if "None" in text else {"type": "string"}
        if f.name in units:
            entry["description"] = units[f.name]
        props[f.name] = entry
    return {**_T, **props}


SCHEMAS: dict[str, tuple[str, bytes]] = {
    TRUTH_TOPIC: ("stemu.Truth", _object_schema("stemu.Truth", "Truth at a frame's mid-exposure", _dataclass_props(
        Truth, {"sensor_from_icrf_xyzw": "quaternion, scalar last, w >= 0",
                "body_from_icrf_xyzw": "quaternion, scalar last, w >= 0",
                "rate_body_rad_s": "body rate in the body frame, rad/s",
                "wheel_speeds_rad_s": "reaction wheel speeds, rad/s",
                "sun_icrf": "unit vector to the Sun, ICRF", "moon_icrf": "unit vector to the Moon, ICRF",
                "earth_icrf": "unit vector to the Earth centre, ICRF"}))),
    OUTPUT_TOPIC: ("stemu.TrackerOutput", _object_schema(
        "stemu.TrackerOutput", "The tracker firmware's report of one frame", _dataclass_props(
            TrackerOutput, {"quaternion_xyzw": "sensor_from_icrf, scalar last, w >= 0",
                            "sigma_arcsec": "1-sigma attitude uncertainty about sensor x, y, z, arcsec",
                            "centroids": "(x_px, y_px, magnitude), brightest first",
                            "matched": "(catalog_id, x_px, y_px, err_x_px, err_y_px)"}) | {
            "t_out_ns": {"type": "integer", "description": "simulation time the output went out on the link, ns"}})),
    IMAGE_TOPIC: ("foxglove.CompressedImage", _object_schema(
        "foxglove.CompressedImage", "The rendered frame, PNG (16-bit grey when the detector is)", {
            **_T, "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"},
                                                                 "nsec": {"type": "integer"}}},
            "frame_id": {"type": "string"}, "format": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64"}})),
    EVENT_TOPIC: ("stemu.Event", _object_schema(
        "stemu.Event", "A named event (timeline event, injected fault, run note)",
        {**_T, "name": {"type": "string"}, "fields": {"type": "object"}})),
}
HEAD_SCHEMAS: dict[str, tuple[str, bytes]] = {
    "output": SCHEMAS[OUTPUT_TOPIC],
    "image": SCHEMAS[IMAGE_TOPIC],
    "truth": ("stemu.HeadTruth", _object_schema("stemu.HeadTruth", "A tracker head's truth at mid-exposure", {
        **_T, "head": {"type": "string"},
        "sensor_from_icrf_xyzw": dict(_VEC, description="quaternion, scalar last, w >= 0"),
        "n_stars_in_view": {"type": "integer"}, "blinded_by": {"type": ["string", "null"]}})),
}
RAW_BYTES_SCHEMA = ("stemu.RawBytes", _object_schema(
    "stemu.RawBytes", "Raw bytes on one link: rx = flight computer -> emulator, tx = emulator -> flight computer",
    {**_T, "link": {"type": "string"}, "direction": {"type": "string", "enum": ["rx", "tx"]},
     "data": {"type": "string", "contentEncoding": "base64"}}))


# --- the writer ------------------------------------------------------------------------------

class Recorder:
    """Writes one run to ``path`` (MCAP); a listener of frames, link bytes and events.

    Args:
        path: the ``.mcap`` file to create (replaced if it exists).
        scenario: the effective scenario of the run (its TOML and seed are stored).
        images: also record each frame's image as PNG (when the frame carries one).
        flush_interval_s: close the current chunk and flush the file at least this often (wall).
        chunk_size: a chunk is closed when it holds this many bytes, whatever the time.
        metadata: extra ``stemu.recording`` metadata (e.g. ``pacing``, ``obc``), strings.
    """

    def __init__(self, path: str | Path, scenario: Scenario, *, images: bool = False,
                 flush_interval_s: float = 0.5, chunk_size: int = 512 * 1024,
                 metadata: dict[str, str] | None = None) -> None:
        from mcap.writer import CompressionType, Writer

        if not 0 < flush_interval_s <= 3600:
            raise ValueError(f"flush_interval_s must be in (0, 3600] s, got {flush_interval_s}")
        if not 1024 <= chunk_size <= 64 * 2**20:
            raise ValueError(f"chunk_size must be in [1 KiB, 64 MiB], got {chunk_size}")
        self.path = Path(path)
        self.scenario = scenario
        self.images = images
        self.epoch_unix_ns = epoch_unix_ns(scenario.epoch_utc)
        self._flush_ns = int(flush_interval_s * 1e9)
        try:
            self._file = self.path.open("wb")
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot create the recording: {exc.strerror}") from exc
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._lock = threading.Lock()
        self._channels: dict[str, int] = {}
        self._schemas: dict[tuple[str, bytes], int] = {}
        self._sequence = 0
        self._closed = False
        self.wall_ns_in_recorder = 0
        """Wall time spent inside the recorder's listener calls (for the overhead benchmark)."""
        self._start(scenario, metadata or {})

    def _start(self, scenario: Scenario, extra: dict[str, str]) -> None:
        w = self._writer
        w.start(profile=PROFILE, library="stemu emulator.app.recording")
        now = time.time_ns()
        text = scenario_to_toml(scenario)
        w.add_attachment(create_time=now, log_time=self.epoch_unix_ns, name=SCENARIO_ATTACHMENT,
                         media_type="application/toml", data=text.encode())
        w.add_metadata(METADATA_NAME, {
            "format_version": FORMAT_VERSION, "scenario": scenario.name, "seed": str(scenario.seed),
            "epoch_utc": scenario.epoch_utc, "device": scenario.tracker.device, "source": scenario.source,
            "links": json.dumps(scenario.links), "images": str(bool(self.images)).lower(),
            "created_unix_ns": str(now), **{str(k): str(v) for k, v in extra.items()},
        })
        w.flush()
        self._last_flush = time.monotonic_ns()

    # -- listener entry points -----------------------------------------------------------------
    def on_frame(self, result: FrameResult, t_out_ns: int | None = None, *, wall_ns: int | None = None) -> None:
        """Record one frame's truth, tracker output and (if enabled and present) image.

        ``t_out_ns`` is when the tracker's output went out (mid-exposure + exposure/2 + latency),
        the second argument of ``ClosedLoop``'s ``on_frame`` callback; it is stored with the output.
        """
        start = time.perf_counter_ns()
        wall_ns = time.time_ns() if wall_ns is None else wall_ns
        t_ns = result.truth.t_ns
        with self._lock:
            self._put(TRUTH_TOPIC, t_ns, wall_ns, _as_dict(result.truth))
            output = _as_dict(result.output)
            if t_out_ns is not None:
                output["t_out_ns"] = int(t_out_ns)
            self._put(OUTPUT_TOPIC, t_ns, wall_ns, output)
            if self.images and result.image is not None:
                self._put(IMAGE_TOPIC, t_ns, wall_ns, self._image_message(result.image, t_ns))
            for part in getattr(result, "heads", ())[1:]:  # the other heads, each under /heads/<name>/
                self._put(head_topic(part.name, "truth"), t_ns, wall_ns, {
                    "head": part.name, "sensor_from_icrf_xyzw": list(part.sensor_from_icrf_xyzw),
                    "n_stars_in_view": part.n_stars_in_view, "blinded_by": part.blinded_by}, HEAD_SCHEMAS["truth"])
                if part.output is not None:
                    out = _as_dict(part.output)
                    if t_out_ns is not None:
                        out["t_out_ns"] = int(t_out_ns)
                    self._put(head_topic(part.name, "output"), t_ns, wall_ns, out, HEAD_SCHEMAS["output"])
                if self.images and part.image is not None:
                    self._put(head_topic(part.name, "image"), t_ns, wall_ns,
                              self._image_message(part.image, t_ns, part.name), HEAD_SCHEMAS["image"])
            self._maybe_flush()
        self.wall_ns_in_recorder += time.perf_counter_ns() - start

    def on_bytes(self, link_name: str, direction: str, data: bytes, t_ns: int, wall_ns: int) -> None:
        """Record raw link bytes (the ``firmware_bridge.ByteListener`` signature)."""
        start = time.perf_counter_ns()
        topic = link_topic(link_name, direction)
        message = {"link": link_name, "direction": direction, "data": base64.b64encode(bytes(data)).decode()}
        with self._lock:
            self._put(topic, t_ns, wall_ns, message, RAW_BYTES_SCHEMA)
            self._maybe_flush()
        self.wall_ns_in_recorder += time.perf_counter_ns() - start

    def on_event(self, name: str, t_ns: int, fields: dict | None = None, wall_ns: int | None = None) -> None:
        """Record a named event (e.g. a timeline event applied, a fault injected)."""
        start = time.perf_counter_ns()
        wall_ns = time.time_ns() if wall_ns is None else wall_ns
        with self._lock:
            self._put(EVENT_TOPIC, t_ns, wall_ns, {"name": str(name), "fields": _jsonable(fields or {})})
            self._maybe_flush()
        self.wall_ns_in_recorder += time.perf_counter_ns() - start

    def write(self, topic: str, t_ns: int, wall_ns: int, body: dict, schema: tuple[str, bytes]) -> None:
        """Record one message of another channel (the view channels of ``emulator.app.topics``)."""
        start = time.perf_counter_ns()
        with self._lock:
            self._put(topic, t_ns, wall_ns, body, schema)
            self._maybe_flush()
        self.wall_ns_in_recorder += time.perf_counter_ns() - start

    def flush(self) -> None:
        """Close the current chunk and push everything to the operating system."""
        with self._lock:
            if not self._closed:
                self._writer.flush()
                self._last_flush = time.monotonic_ns()

    def close(self) -> None:
        """Write the summary (indexes, statistics) and close the file; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.finish()
            finally:
                self._file.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals ---------------------------------------------------------------------------
    def _put(self, topic: str, t_ns: int, wall_ns: int, body: dict, schema: tuple[str, bytes] | None = None) -> None:
        if self._closed:
            raise RecordingError(f"{self.path}: the recording is closed")
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._register(topic, schema or SCHEMAS[topic])
        data = json.dumps({"t_ns": int(t_ns), "wall_ns": int(wall_ns), **body}, separators=(",", ":"))
        self._sequence += 1
        self._writer.add_message(channel, log_time=max(0, self.epoch_unix_ns + int(t_ns)), data=data.encode(),
                                 publish_time=int(wall_ns), sequence=self._sequence)

    def _register(self, topic: str, schema: tuple[str, bytes]) -> int:
        name, text = schema
        key = (name, text)  # two channels may share a schema name with different texts (the two images)
        if key not in self._schemas:
            self._schemas[key] = self._writer.register_schema(name=name, encoding="jsonschema", data=text)
        channel = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=self._schemas[key])
        self._channels[topic] = channel
        return channel

    def _maybe_flush(self) -> None:
        if time.monotonic_ns() - self._last_flush >= self._flush_ns:
            self._writer.flush()
            self._last_flush = time.monotonic_ns()

    def _image_message(self, image: np.ndarray, t_ns: int, frame_id: str | None = None) -> dict:
        import cv2

        ok, png = cv2.imencode(".png", np.ascontiguousarray(image))
        if not ok:  # pragma: no cover - cv2 encodes every uint8/uint16 array
            raise RecordingError(f"cannot PNG-encode an image of dtype {image.dtype} and shape {image.shape}")
        unix = self.epoch_unix_ns + int(t_ns)
        return {"timestamp": {"sec": unix // 1_000_000_000, "nsec": unix % 1_000_000_000},
                "frame_id": frame_id or self.scenario.tracker.sensor, "format": "png",
                "data": base64.b64encode(png.tobytes()).decode()}


def epoch_unix_ns(epoch_utc: str) -> int:
    """Unix nanoseconds of a scenario epoch (ISO 8601 UTC)."""
    try:
        dt = datetime.fromisoformat(epoch_utc.replace("Z", "+00:00"))
    except ValueError as exc:
        raise ScenarioError(f"epoch_utc must be ISO 8601 UTC (e.g. 2026-03-20T12:00:00Z), got {epoch_utc!r}") from exc
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    delta = dt - datetime(1970, 1, 1, tzinfo=UTC)
    return (delta.days * 86400 + delta.seconds) * 1_000_000_000 + delta.microseconds * 1000


def _as_dict(obj: Any) -> dict:
    return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, bytes):
        return base64.b64encode(value).decode()
    return value


# --- the reader ------------------------------------------------------------------------------

@dataclass(frozen=True)
class RecordedMessage:
    """One recorded message.

    ``kind`` is ``truth``, ``output``, ``image``, ``bytes``, ``event``, ``head_output`` or ``head_truth``
    (another head's, ``extra["head"]`` naming it: a ``TrackerOutput``, a dict); ``value`` is then a
    :class:`~emulator.sim.loop.Truth`, a :class:`~emulator.firmware.tracker.TrackerOutput`, a numpy image, the
    ``bytes`` themselves (``link`` and ``direction`` set) or a ``(name, fields)`` pair.
    """

    topic: str
    kind: str
    t_ns: int
    wall_ns: int
    value: Any
    link: str | None = None
    direction: str | None = None
    extra: dict = field(default_factory=dict, compare=False)
    """Recorded fields that are not part of ``value`` (e.g. ``t_out_ns`` of an output)."""


class Recording:
    """A stemu MCAP recording, opened for reading; iterate it for :class:`RecordedMessage` s.

    Opening checks the file (magic, profile, scenario attachment) and raises one
    :class:`RecordingError` if it is not a stemu recording; a file without its summary (killed
    run) is read up to its last intact chunk with one :class:`RecordingTruncatedWarning`.
    """

    def __init__(self, path: str | Path, *, warn: bool = True) -> None:
        self.path = Path(path)
        self.truncated = False
        self.truncation_reason = ""
        self.metadata: dict[str, str] = {}
        self.scenario_text = ""
        self.message_count = 0
        self._scan()
        if self.truncated and warn:
            warnings.warn(self.truncation_note, RecordingTruncatedWarning, stacklevel=2)

    @property
    def truncation_note(self) -> str:
        return (f"{self.path}: the recording is truncated ({self.truncation_reason}); "
                f"using the {self.message_count} messages up to its last intact chunk")

    @property
    def seed(self) -> int:
        return int(self.metadata["seed"])

    @property
    def scenario(self) -> Scenario:
        """The recorded (effective) scenario, validated again."""
        try:
            data = tomllib.loads(self.scenario_text)
        except tomllib.TOMLDecodeError as exc:
            raise RecordingError(f"{self.path}: the attached scenario is not valid TOML: {exc}") from exc
        return scenario_from_dict(data, source=f"{self.path}:{SCENARIO_ATTACHMENT}")

    def __iter__(self) -> Iterator[RecordedMessage]:
        channels: dict[int, str] = {}
        for record in self._records():
            kind = type(record).__name__
            if kind == "Channel":
                channels[record.id] = record.topic
            elif kind == "Message":
                topic = channels.get(record.channel_id)
                if topic is not None:
                    yield _decode(topic, record.data)

    def messages(self, kind: str | None = None, topic: str | None = None) -> list[RecordedMessage]:
        return [m for m in self if (kind is None or m.kind == kind) and (topic is None or m.topic == topic)]

    def truth(self) -> list[Truth]:
        return [m.value for m in self if m.kind == "truth"]

    def outputs(self, head: str | None = None) -> list[TrackerOutput]:
        """Head 0's outputs (``/tracker/output``), or those of another head ``head`` (``/heads/<head>/output``)."""
        if head is None:
            return [m.value for m in self if m.kind == "output"]
        return [m.value for m in self if m.kind == "head_output" and m.extra.get("head") == head]

    def link_bytes(self, link: str, direction: str) -> list[RecordedMessage]:
        """The byte chunks of one link and direction, in recorded order."""
        return [m for m in self if m.kind == "bytes" and m.link == link and m.direction == direction]

    def links(self) -> list[str]:
        return sorted({m.link for m in self if m.kind == "bytes"})

    # -- internals ---------------------------------------------------------------------------
    def _records(self) -> Iterator[Any]:
        """Records in file order; stops quietly at the truncation point found by ``_scan``."""
        from mcap.stream_reader import StreamReader

        with self._open() as fobj:
            try:
                yield from StreamReader(fobj, validate_crcs=True).records
            except _truncation_errors():
                return

    def _open(self):
        try:
            return self.path.open("rb")
        except FileNotFoundError:
            raise RecordingError(f"{self.path}: no such recording") from None
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot open the recording: {exc.strerror}") from exc

    def _scan(self) -> None:
        from mcap.stream_reader import StreamReader

        with self._open() as fobj:
            head = fobj.read(len(_MAGIC))
            if head != _MAGIC:
                what = "it is empty" if not head else f"it starts with {head!r}"
                raise RecordingError(f"{self.path}: not an MCAP recording ({what}); expected a stemu .mcap file")
            fobj.seek(0)
            header, footer = None, False
            try:
                for record in StreamReader(fobj, validate_crcs=True).records:
                    kind = type(record).__name__
                    if kind == "Header":
                        header = record
                    elif kind == "Metadata" and record.name == METADATA_NAME:
                        self.metadata = dict(record.metadata)
                    elif kind == "Attachment" and record.name == SCENARIO_ATTACHMENT:
                        self.scenario_text = record.data.decode()
                    elif kind == "Message":
                        self.message_count += 1
                    elif kind == "Footer":
                        footer = True
            except _truncation_errors() as exc:
                self.truncated = True
                self.truncation_reason = _describe(exc)
            if not footer and not self.truncated:  # pragma: no cover - the stream reader stops at a footer
                self.truncated, self.truncation_reason = True, "no footer"
        self._check(header)

    def _check(self, header: Any) -> None:
        if header is None:
            raise RecordingError(f"{self.path}: the MCAP file is truncated before its header; nothing to read")
        if header.profile != PROFILE:
            raise RecordingError(f"{self.path}: an MCAP file but not a stemu recording "
                                 f"(profile {header.profile!r}, library {header.library!r})")
        if not self.metadata or not self.scenario_text:
            raise RecordingError(f"{self.path}: a stemu recording without its scenario/seed record "
                                 f"({self.truncation_reason or 'missing'}); it cannot be replayed")


def _truncation_errors() -> tuple[type[BaseException], ...]:
    from mcap.exceptions import McapError
    from mcap.stream_reader import CRCValidationError

    errors: list[type[BaseException]] = [McapError, CRCValidationError, struct.error, EOFError, ValueError]
    try:
        import zstandard

        errors.append(zstandard.ZstdError)
    except ImportError:  # pragma: no cover
        pass
    return tuple(errors)


def _describe(exc: BaseException) -> str:
    name = type(exc).__name__
    if name == "EndOfFile":
        return "the file ends inside a record"
    return f"{name}: {exc}" if str(exc) else name


def _decode(topic: str, data: bytes) -> RecordedMessage:
    body = json.loads(data)
    t_ns, wall_ns = body["t_ns"], body.pop("wall_ns")
    if topic == TRUTH_TOPIC:
        return RecordedMessage(topic, "truth", t_ns, wall_ns, _build(Truth, body))
    if topic == OUTPUT_TOPIC:
        extra = {"t_out_ns": body.pop("t_out_ns")} if "t_out_ns" in body else {}
        return RecordedMessage(topic, "output", t_ns, wall_ns, _build(TrackerOutput, body), extra=extra)
    if topic == IMAGE_TOPIC:
        import cv2

        png = np.frombuffer(base64.b64decode(body["data"]), dtype=np.uint8)
        return RecordedMessage(topic, "image", t_ns, wall_ns, cv2.imdecode(png, cv2.IMREAD_UNCHANGED))
    if topic == EVENT_TOPIC:
        return RecordedMessage(topic, "event", t_ns, wall_ns, (body["name"], body["fields"]))
    if topic.startswith("/heads/") and topic.count("/") == 3:  # another head: /heads/<name>/<part>
        head, part = topic.split("/")[2:]
        if part == "output":
            extra = {"head": head, **({"t_out_ns": body.pop("t_out_ns")} if "t_out_ns" in body else {})}
            return RecordedMessage(topic, "head_output", t_ns, wall_ns, _build(TrackerOutput, body), extra=extra)
        if part == "truth":
            return RecordedMessage(topic, "head_truth", t_ns, wall_ns, body, extra={"head": head})
    if topic.startswith("/link/") and topic.endswith(("/rx", "/tx")):  # not the view's /decoded, /stats
        return RecordedMessage(topic, "bytes", t_ns, wall_ns, base64.b64decode(body["data"]),
                               link=body["link"], direction=body["direction"])
    return RecordedMessage(topic, "other", t_ns, wall_ns, body)


def _build(cls: type, body: dict) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: _tuples(v) for k, v in body.items() if k in names})


def _tuples(value: Any) -> Any:
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


# --- the scenario as TOML ----------------------------------------------------------------------

def scenario_to_toml(scenario: Scenario) -> str:
    """TOML text that :func:`~emulator.sim.scenario.scenario_from_dict` reads back to an equal scenario."""
    lines: list[str] = []
    tables: list[tuple[str, dict]] = []
    for f in dataclasses.fields(scenario):
        value = getattr(scenario, f.name)
        if f.name in ("source", "timeline", "trackers") or value is None or (
                f.name == "tracker" and scenario.trackers):  # the heads are [[trackers]] tables below
            continue
        if f.name == "gyro":  # one flat [gyro] table: link, mount and the error-model fields
            errors = value.errors
            tables.append(("gyro", {"link": value.link, "gyro_from_body_xyzw": value.gyro_from_body_xyzw,
                                    **{g.name: getattr(errors, g.name) for g in dataclasses.fields(errors)}}))
        elif dataclasses.is_dataclass(value):
            tables.append((f.name, {g.name: getattr(value, g.name) for g in dataclasses.fields(value)}))
        elif isinstance(value, dict):
            tables.append((f.name, value))
        else:
            lines.append(f"{f.name} = {_toml_value(value)}")
    for name, table in tables:
        lines += ["", f"[{name}]"]
        lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items() if v is not None]
    for head in scenario.trackers:  # one flat table per head: its own keys, then its TrackerConfig's
        lines += ["", "[[trackers]]"]
        own = {"name": head.name, "link": head.link, "body_from_sensor_xyzw": head.body_from_sensor_xyzw,
               "position_m": head.position_m}
        config = {g.name: getattr(head.config, g.name) for g in dataclasses.fields(head.config) if g.name != "sensor"}
        lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in {**own, **config}.items() if v is not None]
    for event in scenario.timeline:
        lines += ["", "[[timeline]]", f"t_s = {_toml_value(event.t_s)}", f"event = {_toml_value(event.event)}"]
        lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in event.params.items()]
    return "\n".join(lines) + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if value != value or value in (float("inf"), float("-inf")):
            raise ValueError(f"cannot write a non-finite number {value!r} to a scenario file")
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise ValueError(f"cannot write a {type(value).__name__} to a scenario file")


def _toml_key(key: object) -> str:
    key = str(key)
    return key if key and all(c.isalnum() or c in "-_" for c in key) and key.isascii() else json.dumps(key)
