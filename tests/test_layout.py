"""Test module basenames are unique: pytest's default (prepend) import mode needs it, and a clash
stops the whole run at collection on a clean checkout."""

from __future__ import annotations

from collections import Counter
from pathlib import Path


def test_test_module_names_are_unique():
    names = Counter(p.name for p in Path(__file__).resolve().parent.rglob("test_*.py"))
    assert [n for n, k in names.items() if k > 1] == []
