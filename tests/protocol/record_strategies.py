"""Hypothesis strategies that build any fixed-layout record from its LAYOUT."""

from __future__ import annotations

from hypothesis import strategies as st

_INTS = {"B": (0, 255), "H": (0, 65535), "h": (-32768, 32767), "I": (0, 2**32 - 1),
         "i": (-(2**31), 2**31 - 1), "Q": (0, 2**64 - 1)}


def scalar(code: str, finite: bool = False) -> st.SearchStrategy:
    if code == "f":
        return st.floats(width=32, allow_nan=False, allow_infinity=not finite)
    lo, hi = _INTS[code]
    return st.integers(lo, hi)


def field(codes: str, count: int, finite: bool = False) -> st.SearchStrategy:
    if len(codes) == 1 and count == 1:
        return scalar(codes, finite)
    if len(codes) == 1:
        return st.tuples(*[scalar(codes, finite)] * count)
    item = st.tuples(*[scalar(c, finite) for c in codes])
    return st.tuples(*[item] * count)


def record(cls, finite: bool = False) -> st.SearchStrategy:
    return st.builds(cls, *[field(codes, count, finite) for _, codes, count in cls.LAYOUT])
