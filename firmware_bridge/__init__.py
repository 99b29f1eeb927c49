"""The link to the flight computer: transports, pacing, device endpoints, the reference OBC.

Links are opened by URL (:func:`open_link`): ``pty://[/stable/symlink]``,
``serial:///dev/ttyUSB0?baud=115200&parity=N``, ``tcp://127.0.0.1:PORT`` and ``mem://name``;
every URL takes ``?baud=`` (the wire rate; pty and tcp default to 115200, 8N1).
"""

from __future__ import annotations

from firmware_bridge.cpu_isolation import CpuIsolation, IsolationReport
from firmware_bridge.errors import (
    BackendImportError,
    BridgeError,
    LinkClosedError,
    LinkError,
    LinkTimeoutError,
    LinkUnavailableError,
    LockstepTimeoutError,
    UnknownSchemeError,
    UrlError,
)
from firmware_bridge.kernel_workers import WorkerBoost
from firmware_bridge.link import Link, LinkStats, WrappedLink, innermost, wait_readable
from firmware_bridge.memory_link import MemoryLink, memory_pair
from firmware_bridge.pacing import BytePacer, LockstepPacer, Pacer, PacingSummary, RealTimePacer
from firmware_bridge.registry import SCHEMES, link_baud, open_link
from firmware_bridge.spy_link import ByteEvent, ByteListener, ByteLog, SpyLink
from firmware_bridge.stop import StopRequest, StopRequestedError, StopSignal
from firmware_bridge.wire import WireLink

__all__ = [
    "SCHEMES",
    "BackendImportError",
    "BridgeError",
    "ByteEvent",
    "ByteListener",
    "ByteLog",
    "BytePacer",
    "CpuIsolation",
    "IsolationReport",
    "Link",
    "LinkClosedError",
    "LinkError",
    "LinkStats",
    "LinkTimeoutError",
    "LinkUnavailableError",
    "LockstepPacer",
    "LockstepTimeoutError",
    "MemoryLink",
    "Pacer",
    "PacingSummary",
    "RealTimePacer",
    "SpyLink",
    "StopRequest",
    "StopRequestedError",
    "StopSignal",
    "UnknownSchemeError",
    "UrlError",
    "WrappedLink",
    "WireLink",
    "WorkerBoost",
    "innermost",
    "link_baud",
    "memory_pair",
    "open_link",
    "wait_readable",
]
