"""Fixed-layout little-endian records: the codec under every parameter and telemetry payload.

A subclass is a frozen dataclass that declares ``LAYOUT``: ``(field, struct codes, count)``
triples in wire order. One code and count 1 is a scalar; one code and count > 1 a tuple of
scalars; several codes a tuple of ``count`` tuples (repeated sub-records such as centroids).

Construction validates shapes and ranges (:class:`~protocol.errors.ParameterError`) and packs
once; ``pack()`` returns those bytes. With ``NORMALISE`` (the default, used by parameters)
float fields are then replaced by their binary32 value, so a record equals its decoded wire
form; telemetry records turn it off because the device builds one per camera frame.
"""

from __future__ import annotations

import struct
from dataclasses import astuple, dataclass
from itertools import chain
from typing import Any, ClassVar, TypeVar

from .errors import LengthError, ParameterError

__all__ = ["Record"]

R = TypeVar("R", bound="Record")


@dataclass(frozen=True)
class Record:
    """Base of fixed-layout payload records (``pack`` / ``unpack``)."""

    LAYOUT: ClassVar[tuple[tuple[str, str, int], ...]] = ()
    _STRUCT: ClassVar[struct.Struct] = struct.Struct("<")
    _PLAN: ClassVar[tuple[tuple[str, int, int, int], ...]] = ()
    _HAS_FLOAT: ClassVar[bool] = False
    NORMALISE: ClassVar[bool] = True
    """Round float fields to their binary32 wire value at construction (off for hot-path telemetry)."""
    _CHECKS: ClassVar[tuple[tuple[str, int, int, int], ...]] = ()
    _FLATTEN: ClassVar[Any] = None

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls._STRUCT = struct.Struct("<" + "".join(codes * count for _, codes, count in cls.LAYOUT))
        # (field, kind 0 scalar / 1 flat tuple / 2 tuple of tuples, count, width)
        cls._PLAN = tuple((name, 0 if count == 1 and len(codes) == 1 else 1 if len(codes) == 1 else 2,
                           count, len(codes)) for name, codes, count in cls.LAYOUT)
        cls._HAS_FLOAT = any(c in "fd" for _, codes, _ in cls.LAYOUT for c in codes)
        cls._CHECKS = tuple(p for p in cls._PLAN if p[1])
        # a generated flattener (field dict -> wire-order tuple), as dataclasses generates __init__
        parts = [f"d[{name!r}]," if kind == 0 else f"*d[{name!r}]," if kind == 1 else f"*_chain(d[{name!r}]),"
                 for name, kind, _, _ in cls._PLAN]
        cls._FLATTEN = staticmethod(eval("lambda d: (" + "".join(parts) + ")",  # noqa: S307 - built from LAYOUT
                                         {"_chain": chain.from_iterable}))

    @classmethod
    def size(cls) -> int:
        """Payload size in bytes."""
        return cls._STRUCT.size

    def _shape_error(self, name: str, count: int, width: int) -> ParameterError:
        what = f"a tuple of {count} items" if width == 1 else f"{count} tuples of {width} values"
        return ParameterError(f"{type(self).__name__}.{name} must be {what}")

    def __post_init__(self) -> None:
        cls = type(self)
        values = self.__dict__
        for name, kind, count, width in cls._CHECKS:
            value = values[name]
            if not isinstance(value, tuple) or len(value) != count:
                raise self._shape_error(name, count, width)
            if kind == 2:
                for item in value:
                    if not isinstance(item, tuple) or len(item) != width:
                        raise self._shape_error(name, count, width)
        flat = cls._FLATTEN(values)
        try:
            packed = cls._STRUCT.pack(*flat)
        except (struct.error, OverflowError) as exc:
            raise ParameterError(f"{cls.__name__}: a field does not fit its wire type "
                                 f"({exc}); layout {cls.LAYOUT}") from exc
        object.__setattr__(self, "_wire", packed)
        if cls._HAS_FLOAT and cls.NORMALISE:
            back = cls._STRUCT.unpack(packed)
            if back != flat:
                # hold exactly the wire values (floats rounded to binary32): records compare by wire value
                for (name, _, _, _), value in zip(cls._PLAN, cls._regroup(back), strict=True):
                    object.__setattr__(self, name, value)

    def pack(self) -> bytes:
        """Wire bytes of this record."""
        return self.__dict__["_wire"]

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
        for _, kind, count, width in cls._PLAN:
            if kind == 0:
                values.append(flat[i])
                i += 1
            elif kind == 1:
                values.append(flat[i:i + count])
                i += count
            else:
                values.append(tuple(flat[j:j + width] for j in range(i, i + count * width, width)))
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

