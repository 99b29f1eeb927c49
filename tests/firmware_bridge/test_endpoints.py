"""Wheel and tracker endpoints: NSP multi-drop on one link, MuJoCo binding, bad input lines."""

from __future__ import annotations

import logging
import math
import struct

import numpy as np
import pytest

from emulator.world import Spacecraft, SpacecraftConfig
from firmware_bridge.endpoints import EmulatedWheel, TrackerEndpoint, WheelEndpoint
from protocol import nsp, wheel
from protocol.report import FrameReport
from protocol.sagitta import SagittaReader, TelemetryReply, encode_boot, encode_set_parameter
from protocol.sagitta_device import SagittaDevice
from protocol.sagitta_params import Subscription
from protocol.slip import SlipDecoder
from protocol.wheel_device import WheelDevice


@pytest.fixture
def spacecraft():
    return Spacecraft(SpacecraftConfig(gravity_gradient=False))


@pytest.fixture
def bus(pair_factory, spacecraft):
    link, far = pair_factory("mem", "wheels")
    wheels = [EmulatedWheel(WheelDevice("rw4-12", 0x20 + k), spacecraft, k) for k in range(4)]
    return WheelEndpoint("wheels", link, wheels), far.link


def _exchange(endpoint, far, frame: bytes, t_ns: int = 0) -> list[nsp.NspMessage]:
    far.write(frame)
    for _ in range(50):
        if endpoint.service(t_ns):
            break
    dec = SlipDecoder()
    out = []
    while True:
        data = far.read(4096, timeout=0.05)
        if not data:
            return out
        out += [nsp.decode(f) for f in dec.feed(data)]


def _init_all(endpoint, far):
    for k in range(4):
        (reply,) = _exchange(endpoint, far, wheel.encode_init(address=0x20 + k))
        assert reply.ack


def test_multidrop_addressing_only_the_addressed_wheel_answers(bus):
    endpoint, far = bus
    _init_all(endpoint, far)
    replies = _exchange(endpoint, far, wheel.encode_ping(address=0x22))
    assert len(replies) == 1
    assert replies[0].src == 0x22 and replies[0].dst == nsp.HOST_ADDRESS and replies[0].ack
    assert replies[0].data == b"RW4-12 EMU"
    assert _exchange(endpoint, far, wheel.encode_ping(address=0x30)) == []  # nobody there


def test_the_addressed_wheel_answers_first_and_every_wheel_still_sees_every_frame(bus):
    """A single request goes to its wheel before the others decode it (its reply leaves first);
    every other wheel still takes the same bytes (counted as addressed elsewhere), and several
    frames in one read keep the wheels' order."""
    endpoint, far = bus
    _init_all(endpoint, far)
    order = []
    for w in endpoint.wheels:
        w.receive = (lambda f, name: lambda data, t_ns, link: (order.append(name), f(data, t_ns, link))[1])(
            w.receive, w.device.address)
    (reply,) = _exchange(endpoint, far, wheel.encode_ping(address=0x23))
    assert reply.src == 0x23 and reply.ack
    assert order == [0x23, 0x20, 0x21, 0x22]
    assert [w.device.stats.foreign_address for w in endpoint.wheels] == [4, 4, 4, 3]  # 3 INITs + this PING
    order.clear()
    replies = _exchange(endpoint, far, wheel.encode_ping(address=0x22) + wheel.encode_ping(address=0x21))
    assert order == [0x20, 0x21, 0x22, 0x23]  # two frames: the bus order, replies by wheel
    assert [r.src for r in replies] == [0x21, 0x22]


def test_torque_command_spins_the_mujoco_wheel_and_speed_reads_back(bus, spacecraft):
    endpoint, far = bus
    _init_all(endpoint, far)
    (ack,) = _exchange(endpoint, far, wheel.encode_write_mode("torque", 0.01, address=0x21))
    assert ack.ack
    spacecraft.step_to(2_000_000_000)
    speeds = spacecraft.wheel_speeds()
    j = spacecraft.config.wheels[1].inertia_kg_m2
    # 0.01 N m for 2 s on the rotor, less friction (<= 5e-5 N m Coulomb + viscous): independent truth.
    assert speeds[1] == pytest.approx(0.01 * 2.0 / j, rel=0.02)
    # The other rotors only see the bus reaction (relative speed), three orders smaller.
    assert abs(speeds[0]) < 1e-3 * speeds[1] and abs(speeds[2]) < 1e-3 * speeds[1]
    (reply,) = _exchange(endpoint, far, wheel.encode_read(0x15, address=0x21), t_ns=2_000_000_000)
    file, value = wheel.decode_read_reply(reply)
    assert file == 0x15 and value == pytest.approx(np.float32(speeds[1]), rel=1e-6)
    (reply,) = _exchange(endpoint, far, wheel.encode_read(0x1F, address=0x21), t_ns=2_000_000_000)
    _, current = wheel.decode_read_reply(reply)
    phys = endpoint.wheels[1].physics
    assert current == pytest.approx(0.01 / phys.torque_constant_nm_a + phys.idle_current_a, rel=1e-5)
    assert endpoint.writes() == [0, 1, 0, 0]


def test_beyond_the_wheel_limit_is_clipped_and_logged(bus, spacecraft, caplog):
    endpoint, far = bus
    _init_all(endpoint, far)
    limit = spacecraft.config.wheels[0].max_torque_nm
    assert limit == endpoint.wheels[0].device.limits.max_torque_nm  # one wheel: what the device reports
    with caplog.at_level(logging.WARNING, logger="firmware_bridge"):
        (ack,) = _exchange(endpoint, far, wheel.encode_write_mode("torque", -2.5 * limit, address=0x20))
    assert ack.ack  # executed at the limit, not refused
    assert any("[wheels]" in r.message and "clipped 1 command" in r.message for r in caplog.records)
    assert endpoint.wheels[0].device.command.setpoint == -limit
    spacecraft.step_to(1_000_000_000)
    assert spacecraft.wheel_motor_torques()[0] == pytest.approx(-limit)
    assert endpoint.wheels[0].clipped == 1 and endpoint.writes()[0] == 1


def test_a_wheel_torque_pushes_the_body_the_other_way(bus, spacecraft):
    """Sign convention (docs/protocol-mapping.md): a positive torque spins the rotor up about its
    own axis a_k and turns the body about -a_k (angular momentum is conserved)."""
    endpoint, far = bus
    _init_all(endpoint, far)
    _exchange(endpoint, far, wheel.encode_write_mode("torque", 0.01, address=0x22))
    spacecraft.step_to(1_000_000_000)
    axis = np.array(spacecraft.config.wheels[2].axis_body)
    assert spacecraft.wheel_speeds()[2] > 0
    assert float(np.dot(spacecraft.rate_body(), axis)) < 0


def test_nan_setpoint_is_nacked_logged_and_leaves_the_command(bus, spacecraft, caplog):
    endpoint, far = bus
    _init_all(endpoint, far)
    _exchange(endpoint, far, wheel.encode_write_mode("torque", 0.005, address=0x23))
    with caplog.at_level(logging.WARNING, logger="firmware_bridge"):
        (nack,) = _exchange(endpoint, far, wheel.encode_write_mode("torque", math.nan, address=0x23))
    assert not nack.ack and nack.src == 0x23
    assert any("[wheels]" in r.message and "NACK" in r.message and "0x23" in r.message for r in caplog.records)
    assert endpoint.wheels[3].device.command.setpoint == pytest.approx(0.005)
    assert endpoint.writes()[3] == 2  # a NACKed write still counts as the OBC's step reply


def test_garbage_and_bad_crc_never_crash_and_name_the_link(bus, caplog):
    endpoint, far = bus
    good = wheel.encode_ping(address=0x20)
    bad_crc = bytearray(good)
    bad_crc[-3] ^= 0x55
    with caplog.at_level(logging.WARNING, logger="firmware_bridge"):
        replies = _exchange(endpoint, far, b"\x00\xffgarbage\xc0\xdb\x01\xc0" + bytes(bad_crc) + good)
    assert len(replies) == 1 and replies[0].src == 0x20  # the good frame after the junk still answered
    lines = [r.message for r in caplog.records]
    assert any(m.startswith("[wheels]") and "bad crc" in m for m in lines)


def test_separate_links_per_wheel(pair_factory, spacecraft):
    eps = []
    for k in range(2):
        link, far = pair_factory("mem", f"w{k}")
        eps.append((WheelEndpoint(f"wheel{k}", link, [EmulatedWheel(WheelDevice("classic"), spacecraft, k)]),
                    far.link))
    for ep, far in eps:
        (reply,) = _exchange(ep, far, wheel.encode_ping("classic"))
        assert reply.src == 0x3E and reply.data == b"SINCLAIR RW EMU"


def test_wheel_endpoint_rejects_duplicate_addresses(pair_factory, spacecraft):
    link, _ = pair_factory("mem", "dup")
    wheels = [EmulatedWheel(WheelDevice("rw4-12", 0x20), spacecraft, k) for k in range(2)]
    with pytest.raises(ValueError, match="distinct NSP addresses"):
        WheelEndpoint("wheels", link, wheels)
    with pytest.raises(ValueError, match="wheel index"):
        EmulatedWheel(WheelDevice(), spacecraft, 9)


def test_tracker_endpoint_pushes_subscribed_solution(pair_factory):
    link, far = pair_factory("mem", "tracker")
    ep = TrackerEndpoint("tracker", link, SagittaDevice())
    reader = SagittaReader()
    far.link.write(encode_boot(1) + encode_set_parameter(Subscription.of(24)))
    for _ in range(20):
        ep.service(0)
    assert ep.commands == 2
    report = FrameReport(t_ns=100_000_000, quaternion_xyzw=(0.0, 0.0, math.sin(0.1), math.cos(0.1)))
    assert ep.on_frame(report, report.t_ns) == 1
    msgs = []
    for _ in range(20):
        msgs += reader.feed(far.link.read(4096, timeout=0.05))
        if any(isinstance(m, TelemetryReply) for m in msgs):
            break
    (tlm,) = [m for m in msgs if isinstance(m, TelemetryReply)]
    assert tlm.asynchronous and tlm.tlm_id == 24
    # identity mounting: the wire carries conj(sensor_from_icrf), w >= 0 (passive sense)
    assert tlm.value.attitude_wxyz == pytest.approx((math.cos(0.1), 0.0, 0.0, -math.sin(0.1)), abs=1e-6)
    _ = struct


def test_one_wheel_the_simulated_rotor_is_the_profile_the_flight_computer_reads():
    """The session's spacecraft is built from the wheel profile's limits; the device reports and
    enforces exactly the rotor MuJoCo spins (inertia, torque, speed and momentum)."""
    from emulator.sim.loop import spacecraft_config
    from emulator.sim.scenario import scenario_from_dict
    from firmware_bridge.endpoints import emulated_wheels, wheel_config_overrides
    from protocol.wheel import PROFILES

    scenario = scenario_from_dict({"name": "one-wheel", "spacecraft": {"gravity_gradient": False}})
    for name in ("rw4-12", "classic"):
        lim = PROFILES[name].limits
        config = spacecraft_config(scenario, wheel_config_overrides(name))
        sc = Spacecraft(config)
        for k, (w, emulated) in enumerate(zip(config.wheels, emulated_wheels(name, sc, [0, 1, 2, 3]), strict=True)):
            assert (w.inertia_kg_m2, w.max_torque_nm, w.max_speed_rad_s) == (
                lim.inertia_kg_m2, lim.max_torque_nm, lim.max_speed_rad_s), (name, k)
            assert emulated.device.limits == lim
