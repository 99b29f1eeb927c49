"""Every test vector of the three specs, byte for byte (vectors transcribed in tests/data/protocol)."""

from __future__ import annotations

import math
import struct

import pytest
from protocol_vectors import hx, load

from protocol import nsp, sagitta, slip, st16, wheel
from protocol.checks import crc16_mcrf4xx, crc16_mcrf4xx_reference, xxh32
from protocol.nsp import NspMessage
from protocol.sagitta_params import Mounting, Subscription
from protocol.sagitta_tlm import SagittaSolution, Temperature

SAG = load("sagitta_vectors.json")
ST16 = load("st16_vectors.json")
WHEEL = load("wheel_vectors.json")


def test_check_values():
    assert xxh32(b"", 0) == int(SAG["checks"]["xxh32_empty_seed0"], 16)
    check = int(ST16["checks"]["crc16_mcrf4xx_123456789"], 16)
    assert crc16_mcrf4xx(b"123456789") == check == crc16_mcrf4xx_reference(b"123456789")


def _sagitta_encode(v: dict) -> bytes:
    a = v.get("args", {})
    kind = v["kind"]
    if kind == "boot":
        return sagitta.encode_boot(a["region"])
    if kind == "request_telemetry":
        return sagitta.encode_request_telemetry(a["tlm_id"])
    if kind == "request_parameter":
        return sagitta.encode_request_parameter(a["param_id"])
    if kind == "set_subscription":
        return sagitta.encode_set_parameter(Subscription.of(*a["ids"]))
    if kind == "set_mounting":
        return sagitta.encode_set_parameter(Mounting(tuple(a["wxyz"])))
    if kind == "set_time":
        return sagitta.encode_set_time(a["unix_time_us"])
    if kind == "set_parameter_reply":
        return sagitta.SetParameterReply(a["param_id"], a["status"]).encode()
    if kind == "action_reply":
        return sagitta.ActionReply(a["action_id"], a["status"]).encode()
    if kind == "solution":
        q = tuple(a["q_wxyz"])
        sol = SagittaSolution(q, a["confidence"], q, a["n_removed"], a["n_centroided"], a["n_matched"], q,
                              a["lisa_percentage_close"], a["lisa_n_close"], a["tracker_mode"], a["valid"],
                              a["stable_count"], a["strategy"])
        return sagitta.TelemetryReply(24, 0, a["counter"], a["unix_time_us"], sol.pack()).encode()
    assert kind == "async_temperature"
    tlm = Temperature(a["mcu_c"], a["cmos_c"], a["fpga_c"])
    return sagitta.TelemetryReply(27, 0, a["counter"], a["unix_time_us"], tlm.pack(), asynchronous=True).encode()


@pytest.mark.parametrize("v", SAG["vectors"], ids=lambda v: v["name"])
def test_sagitta_vector_encodes_byte_for_byte(v):
    assert _sagitta_encode(v) == hx(v["wire"])


@pytest.mark.parametrize("v", SAG["vectors"], ids=lambda v: v["name"])
def test_sagitta_vector_decodes_and_hash_matches(v):
    frame = slip.decode(hx(v["wire"]))
    if "xxh32" in v:
        assert struct.unpack("<I", frame[-4:])[0] == int(v["xxh32"], 16) == xxh32(frame[:-4])
    msg = sagitta.decode(frame)
    assert msg.encode() == hx(v["wire"])
    assert msg.address == 0x21


def test_sagitta_solution_vector_fields():
    v = next(v for v in SAG["vectors"] if v["kind"] == "solution")
    sol = sagitta.decode_solution(hx(v["wire"]))
    a = v["args"]
    w, x, y, z = a["q_wxyz"]
    assert sol.quaternion_xyzw == pytest.approx((x, y, z, w), abs=1e-6)
    assert sol.valid and sol.strategy == 5 and sol.stable_count == 33
    assert (sol.n_removed, sol.n_centroided, sol.n_matched) == (0, 12, 10)
    assert sol.confidence == pytest.approx(0.01) and sol.lisa_percentage_close == pytest.approx(0.8)
    msg = sagitta.decode(slip.decode(hx(v["wire"])))
    assert (msg.counter, msg.unix_time_us, msg.asynchronous) == (7, 1_700_000_000_000_000, False)


def test_sagitta_async_temperature_fields():
    v = next(v for v in SAG["vectors"] if v["kind"] == "async_temperature")
    msg = sagitta.decode(slip.decode(hx(v["wire"])))
    assert msg.asynchronous and msg.value == Temperature(26.0, 24.0, 25.0)


def _st16_encode(v: dict) -> bytes:
    a = v.get("args", {})
    kind = v["kind"]
    if kind == "ping":
        return st16.encode_ping()
    if kind == "init":
        return st16.encode_init(a["start_address"])
    if kind == "combination":
        return st16.encode_combination(a["go"], a["bits"])
    if kind == "go":
        return st16.encode_go(a["go"])
    if kind == "read_result":
        return st16.encode_read_result(a["address"], a["count"])
    assert kind == "reply"
    return NspMessage(0x11, 0x0E, a["code"], hx(a["data"]), poll=True, ack=a["ack"]).encode()


@pytest.mark.parametrize("v", ST16["vectors"], ids=lambda v: v["name"])
def test_st16_vector_encodes_byte_for_byte(v):
    wire = hx(v["wire"])
    assert _st16_encode(v) == wire
    msg = nsp.decode(slip.decode(wire))
    body = msg.message()
    assert body[-2] | (body[-1] << 8) == int(v["crc"], 16)
    assert msg.encode() == wire


def test_st16_combination_reply_frames():
    c = ST16["combination_reply"]
    f = c["fields"]
    memory = bytearray(st16.RESULT_SIZE)
    st16.ST16Result(f["sequence"], f["return_code"], tuple(f["q_xyzw"]), tuple(f["rate"]), f["epoch"],
                    f["detector_temp_raw"], f["processor_temp_raw"]).write_into(memory)
    frames = [
        NspMessage(0x11, 0x0E, 0x12, st16.ResultBlock(0, bytes(memory[0:0x48])).pack(), poll=False, ack=True),
        NspMessage(0x11, 0x0E, 0x12, st16.ResultBlock(0x48, bytes(memory[0x48:0x80])).pack(), poll=True, ack=True),
    ]
    assert [m.encode() for m in frames] == [hx(w) for w in c["frames"]]
    decoded = [nsp.decode(slip.decode(hx(w))) for w in c["frames"]]
    assert [m.mcf for m in decoded] == [0x32, 0xB2]
    assert [int(x, 16) for x in c["crc"]] == [crc16_mcrf4xx(m.message()[:-2]) for m in decoded]
    result = st16.result_from_blocks([st16.decode_result_block(m) for m in decoded])
    assert result.sequence == 42 and result.return_code == 0x5F
    assert result.quaternion_xyzw == tuple(f["q_xyzw"]) and result.epoch == 12345.5
    assert result.detector_temp_raw == 0x0190 and result.processor_temp_raw == 0x40


def _wheel_encode(v: dict, name: str, address: int) -> bytes:
    kind = v["kind"]
    if kind == "init":
        return wheel.encode_init(name, address=address)
    if kind == "ping":
        return wheel.encode_ping(name, address=address)
    if kind == "read":
        return wheel.encode_read(v["file"], name, address=address)
    if kind == "diagnostic":
        return wheel.encode_diagnostic(v["channel"], name, address=address)
    assert kind == "write"
    value = v["value_rpm"] * math.pi / 30 if "value_rpm" in v else v["value"]
    return wheel.encode_write_mode(v["mode"], value, name, address=address)


@pytest.mark.parametrize("v", WHEEL["i2c"]["commands"], ids=lambda v: v["name"])
def test_wheel_i2c_command_vectors(v):
    wire = hx(v["wire"])
    assert _wheel_encode(v, "rw0003-i2c", v["wheel"]) == wire
    msg = nsp.decode_i2c_command(slip.unescape(wire[:-1]), v["wheel"])
    assert crc16_mcrf4xx(msg.message()[:-2]) == int(v["crc"], 16)
    assert msg.src == 0x11 and msg.dst == v["wheel"]


@pytest.mark.parametrize("v", WHEEL["i2c"]["replies"], ids=lambda v: v["name"])
def test_wheel_i2c_reply_vectors(v):
    raw = hx(v["wire"]) + bytes(v["pad"])
    assert len(raw) == nsp.I2C_REPLY_LENGTH
    msg = wheel.decode_reply(raw, "rw0003-i2c", address=v["wheel"])
    code, value = wheel.decode_read_reply(msg)
    assert value == pytest.approx(v["value"], rel=1e-6)
    if v["data"] is not None:
        assert msg.data == hx(v["data"]) and msg.mcf == v["mcf"]
        assert crc16_mcrf4xx(msg.message()[:-2]) == int(v["crc"], 16)
        assert nsp.encode_i2c_reply(msg) == raw


@pytest.mark.parametrize("group", ["classic", "rw4-12"])
def test_wheel_serial_vectors(group):
    g = WHEEL[group]
    for v in g["frames"]:
        wire = hx(v["wire"])
        if v["kind"] == "reply":
            msg = NspMessage.from_mcf(0x11, g["wheel"], v["mcf"], hx(v["data"]))
            assert msg.encode() == wire, v["name"]
            assert wheel.decode_reply(wire, g["profile"]) == msg
        else:
            assert _wheel_encode(v, g["profile"], g["wheel"]) == wire, v["name"]
