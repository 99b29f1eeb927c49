"""The error tree, the public surface, reprs, and the sans-I/O rule of protocol/."""

from __future__ import annotations

import ast
import inspect
import struct
from pathlib import Path

import pytest

import protocol
from protocol import errors, sagitta
from protocol.errors import ChecksumError, LengthError, ParameterError, ProtocolError
from protocol.nsp import NspMessage
from protocol.sagitta_params import Camera

PKG = Path(protocol.__file__).resolve().parent


def test_error_tree_is_drawn_and_rooted_in_value_error():
    classes = [obj for _, obj in inspect.getmembers(errors, inspect.isclass) if issubclass(obj, Exception)]
    assert set(errors.__all__) == {c.__name__ for c in classes}
    for cls in classes:
        assert issubclass(cls, ProtocolError) and issubclass(cls, ValueError)
        assert cls.__name__ in errors.__doc__
    e = ChecksumError("x", expected=1, actual=2, device="nsp", message_id=7, offset=3)
    assert (e.expected, e.actual, e.device, e.message_id, e.offset) == (1, 2, "nsp", 7, 3)
    e = LengthError("y", expected=">= 5", actual=4)
    assert (e.expected, e.actual, e.device) == (">= 5", 4, None)


def test_foreign_errors_are_mapped_with_their_cause():
    with pytest.raises(ParameterError) as info:
        Camera(pga_gain=-1)
    assert isinstance(info.value.__cause__, struct.error)
    with pytest.raises(ParameterError) as info:
        Camera(exposure_s=1e300)
    assert isinstance(info.value.__cause__, OverflowError)


def test_public_names_are_listed_and_exist():
    assert sorted(protocol.__all__) == protocol.__all__
    for name in protocol.__all__:
        assert hasattr(protocol, name)
    assert {"SagittaDevice", "ST16Device", "WheelDevice", "TrackerReport", "SlipDecoder"} <= set(protocol.__all__)


def test_reprs_name_the_fields():
    assert repr(sagitta.RequestTelemetry(24)) == "RequestTelemetry(tlm_id=24, address=33)"
    assert repr(NspMessage(0x0E, 0x11, 0)) == (
        "NspMessage(dst=14, src=17, code=0, data=b'', poll=True, ack=False, b=False)")
    assert "exposure_s=0.05" in repr(Camera())


FORBIDDEN = {"socket", "serial", "threading", "asyncio", "time", "os", "subprocess", "select", "multiprocessing",
             "numpy", "catalog", "emulator", "firmware_bridge"}


@pytest.mark.parametrize("path", sorted(PKG.glob("*.py")), ids=lambda p: p.name)
def test_no_io_clock_or_project_imports(path):
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    assert not names & FORBIDDEN
