"""Link backends chosen by URL scheme, imported lazily.

``open_link("pty:///tmp/stemu/sagitta")`` looks the scheme up in :data:`SCHEMES`, a table of
(module, class) pairs, imports the module only then, and calls the class's ``from_url``.
An unknown scheme raises :class:`UnknownSchemeError` (listing the known ones); a known scheme
whose module fails to import (e.g. pyserial missing) raises :class:`BackendImportError`.
"""

from __future__ import annotations

import importlib
from urllib.parse import parse_qsl, urlsplit

from .errors import BackendImportError, UnknownSchemeError, UrlError
from .link import Link

__all__ = ["SCHEMES", "open_link", "parse_link_url"]

SCHEMES: dict[str, tuple[str, str]] = {
    "pty": ("firmware_bridge.pty_link", "PtyLink"),
    "serial": ("firmware_bridge.serial_link", "SerialLink"),
    "tcp": ("firmware_bridge.tcp_link", "TcpLink"),
    "mem": ("firmware_bridge.memory_link", "MemoryLink"),
}
"""URL scheme -> (module, class). Each class has ``from_url(url, parts, options, name)``."""


def parse_link_url(url: str, name: str | None = None):
    """Split ``url`` into (scheme, parts, options); raise :class:`UrlError` if malformed."""
    if not isinstance(url, str) or "://" not in url:
        raise UrlError(f"link URL must look like scheme://..., got {url!r}; schemes: "
                       f"{', '.join(s + '://' for s in SCHEMES)}", link=name or str(url))
    parts = urlsplit(url)
    options: dict[str, str] = {}
    for key, value in parse_qsl(parts.query, keep_blank_values=True):
        if key in options:
            raise UrlError(f"option {key!r} given twice", link=name or url)
        options[key] = value
    return parts.scheme.lower(), parts, options


def open_link(url: str, *, name: str | None = None) -> Link:
    """Open the link named by ``url`` (``pty://``, ``serial://``, ``tcp://``, ``mem://``)."""
    scheme, parts, options = parse_link_url(url, name)
    try:
        module_name, class_name = SCHEMES[scheme]
    except KeyError:
        raise UnknownSchemeError(
            f"unknown link scheme {scheme!r} in {url!r}; known: {', '.join(s + '://' for s in SCHEMES)}",
            link=name or url) from None
    try:
        module = importlib.import_module(module_name)
        cls = getattr(module, class_name)
    except (ImportError, AttributeError) as exc:
        raise BackendImportError(f"the {scheme}:// backend ({module_name}.{class_name}) failed to import: "
                                 f"{exc}; install its dependency (pyserial for serial://)",
                                 link=name or url) from exc
    return cls.from_url(url, parts, options, name)
