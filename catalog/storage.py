"""On-disk cache of built catalogues and databases (.npz with a JSON header).

The header records the kind of file, its format version, the source catalogue's hash and the
build parameters, so a stale or foreign file is never used: it is rebuilt instead.

The cache folder is ``$STEMU_CACHE_DIR`` when that variable is set (the one documented opt-in),
else ``~/.cache/star-tracker-emulator``.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from catalog.errors import CacheError

__all__ = ["cache_dir", "load_npz", "save_npz"]

FORMAT_VERSION = 1


def cache_dir(explicit: str | os.PathLike | None = None) -> Path:
    """The cache folder (created if missing); :class:`CacheError` if it cannot be written."""
    if explicit is not None:
        path = Path(explicit)
    elif os.environ.get("STEMU_CACHE_DIR"):
        path = Path(os.environ["STEMU_CACHE_DIR"])
    else:
        path = Path.home() / ".cache" / "star-tracker-emulator"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CacheError(
            f"cannot create the cache folder {path} ({exc.strerror}); "
            "set STEMU_CACHE_DIR to a writable folder"
        ) from exc
    if not os.access(path, os.W_OK):
        raise CacheError(
            f"the cache folder {path} is not writable; set STEMU_CACHE_DIR to a writable folder"
        )
    return path


def save_npz(path: Path, header: dict, arrays: dict[str, np.ndarray]) -> None:
    """Write arrays plus a JSON header atomically (a reader never sees half a file)."""
    header = {"format_version": FORMAT_VERSION, **header}
    payload = {"__header__": np.frombuffer(json.dumps(header, sort_keys=True).encode(), dtype=np.uint8)}
    payload.update(arrays)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        with os.fdopen(fd, "wb") as fobj:
            np.savez(fobj, **payload)
        os.replace(tmp, path)
    except OSError as exc:
        raise CacheError(
            f"cannot write {path} ({exc.strerror}); set STEMU_CACHE_DIR to a writable folder"
        ) from exc


def load_npz(path: Path, expected_header: dict) -> dict[str, np.ndarray] | None:
    """Arrays of a cache file whose header matches ``expected_header``; None if absent or stale."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(bytes(data["__header__"]).decode())
            want = {"format_version": FORMAT_VERSION, **expected_header}
            if any(header.get(k) != v for k, v in json.loads(json.dumps(want)).items()):
                return None
            return {k: data[k] for k in data.files if k != "__header__"}
    except (OSError, ValueError, KeyError, json.JSONDecodeError):
        return None  # corrupt or foreign: rebuild
