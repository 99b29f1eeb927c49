"""Fixed-layout little-endian records: the codec under every parameter and telemetry payload.

A subclass is a frozen dataclass that declares ``LAYOUT``: ``(field, struct codes, count)``
triples in wire order. One code and count 1 is a scalar; one code and count > 1 a tuple of
scalars; several codes a tuple of ``count`` tuples (repeated sub-records such as centroids).
"""

from __future__ import annotations

import struct
from dataclasses import astuple, dataclass
from typing import Any, ClassVar, TypeVar

from .errors import LengthError, ParameterError

__all__ = ["Record"]

R = TypeVar("R", bound="Record")


@dataclass(frozen=True)
class Record:
    """Base of fixed-layout payload records (``pack`` / ``unpack``)."""

    LAYOUT: ClassVar[tuple[tuple[str, str, int], ...]] = ()
    _STRUCT: ClassVar[struct.Struct] = struct.Struct("<")

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls._STRUCT = struct.Struct("<" + "".join(codes * count for _, codes, count in cls.LAYOUT))

    @classmethod
    def size(cls) -> int:
        """Payload size in bytes."""
        return cls._STRUCT.size

    def __post_init__(self) -> None:
        for name, codes, count in self.LAYOUT:
            value = getattr(self, name)
            if count == 1 and len(codes) == 1:
                continue
            if not isinstance(value, tuple) or len(value) != count:
                raise ParameterError(f"{type(self).__name__}.{name} must be a tuple of {count} items")
            if len(codes) > 1 and any(not isinstance(v, tuple) or len(v) != len(codes) for v in value):
                raise ParameterError(
                    f"{type(self).__name__}.{name} items must be tuples of {len(codes)} values")
        try:
            packed = self.pack()
        except (struct.error, OverflowError) as exc:
            raise ParameterError(f"{type(self).__name__}: a field does not fit its wire type "
                                 f"({exc}); layout {self.LAYOUT}") from exc
        # hold exactly the wire values (floats rounded to binary32), so records compare by wire value
        for (name, _, _), value in zip(self.LAYOUT, self._regroup(self._STRUCT.unpack(packed)), strict=True):
            object.__setattr__(self, name, value)

    def pack(self) -> bytes:
        """Wire bytes of this record."""
        flat: list[Any] = []
        for name, codes, count in self.LAYOUT:
            value = getattr(self, name)
            if count == 1 and len(codes) == 1:
                flat.append(value)
            elif len(codes) == 1:
                flat.extend(value)
            else:
                for item in value:
                    flat.extend(item)
        return self._STRUCT.pack(*flat)

    @classmethod
    def unpack(cls: type[R], payload: bytes) -> R:
        """Decode ``payload`` (exactly :meth:`size` bytes) into a record."""
        if len(payload) != cls._STRUCT.size:
            raise LengthError(f"{cls.__name__} payload must be {cls._STRUCT.size} bytes, got {len(payload)}",
                              expected=str(cls._STRUCT.size), actual=len(payload))
        return cls(*cls._regroup(cls._STRUCT.unpack(payload)))

    @classmethod
    def _regroup(cls, flat: tuple[Any, ...]) -> list[Any]:
        values: list[Any] = []
        i = 0
        for _, codes, count in cls.LAYOUT:
            width = len(codes)
            if count == 1 and width == 1:
                values.append(flat[i])
                i += 1
            elif width == 1:
                values.append(tuple(flat[i:i + count]))
                i += count
            else:
                values.append(tuple(tuple(flat[i + k * width:i + (k + 1) * width]) for k in range(count)))
                i += count * width
        return values

    def floats(self) -> list[float]:
        """Every float value of the record (for finiteness checks)."""
        out: list[float] = []
        stack: list[Any] = list(astuple(self))
        while stack:
            v = stack.pop()
            if isinstance(v, tuple):
                stack.extend(v)
            elif isinstance(v, float):
                out.append(v)
        return out

