"""Golden vectors from tests/data/protocol/ (transcribed from the specs; see the README there)."""

from __future__ import annotations

import json
from pathlib import Path

VECTORS = Path(__file__).resolve().parent.parent / "data" / "protocol"


def load(name: str) -> dict:
    return json.loads((VECTORS / name).read_text())


def hx(text: str) -> bytes:
    return bytes.fromhex(text)
