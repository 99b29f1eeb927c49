"""Several tracker heads: ``[[trackers]]`` validation, one head per camera from one sky and spacecraft."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emulator.app.recording import scenario_to_toml
from emulator.sim.loop import Simulation
from emulator.sim.scenario import ScenarioError, scenario_from_dict

ORION = [-0.66907604, 0.07268492, 0.0, 0.73963109]  # the default mount's boresight (body -Z) on Orion
# head b: the default mount (180 deg about x) turned -60 deg about body x, written out by hand:
# R_x(-60) * R_x(180) = R_x(120) -> (sin 60, 0, 0, cos 60)
MOUNT_B = [math.sqrt(3) / 2, 0.0, 0.0, 0.5]


def _two_heads(**extra) -> dict:
    data = {"name": "two", "seed": 7, "duration_s": 0.3,
            "spacecraft": {"initial_attitude_xyzw": ORION},
            "trackers": [{"name": "a", "link": "tracker", "device": "sagitta"},
                         {"name": "b", "device": "st16", "body_from_sensor_xyzw": MOUNT_B}],
            "links": {"tracker": "mem://a", "b": "mem://b"}}
    data.update(extra)
    return data


def test_trackers_tables_become_heads_and_head_zero_is_the_tracker():
    sc = scenario_from_dict(_two_heads())
    assert [h.name for h in sc.heads] == ["a", "b"]
    assert [h.link for h in sc.heads] == ["tracker", "b"]  # the link defaults to the head's name
    assert [h.config.device for h in sc.heads] == ["sagitta", "st16"]
    assert sc.tracker is sc.heads[0].config and sc.tracker.sensor == "a"
    assert sc.heads[1].mount_xyzw == tuple(MOUNT_B)


def test_the_single_tracker_table_is_one_head_named_tracker():
    sc = scenario_from_dict({"name": "one", "tracker": {"device": "st16"}})
    (head,) = sc.heads
    assert (head.name, head.link, head.config.device, head.config.sensor) == ("tracker", "tracker", "st16", "tracker")
    assert head.mount_xyzw == (1.0, 0.0, 0.0, 0.0)


def _bad(edit) -> dict:
    data = _two_heads()
    edit(data)
    return data


@pytest.mark.parametrize(("edit", "expected"), [
    (lambda d: d["trackers"][1].update(link="tracker"), "trackers[1].link 'tracker' already carries trackers[0]"),
    (lambda d: d["trackers"][1].update(body_from_sensor_xyzw=[0.9, 0.0, 0.0, 0.5]),
     "trackers[1].body_from_sensor_xyzw must be a rotation"),
    (lambda d: d["trackers"][1].update(body_from_sensor_xyzw=[0.0, 0.0, 1.0]),
     "trackers[1].body_from_sensor_xyzw must be a rotation"),
    (lambda d: d["trackers"][1].update(name="a", link="b"), "trackers[1].name 'a' is already the name of trackers[0]"),
    (lambda d: d["trackers"][1].update(device="astro"), "trackers[1].device must be one of ('sagitta', 'st16')"),
    (lambda d: d["trackers"][1].update(link="nowhere"),
     "trackers[1].link 'nowhere' is not one of the scenario's links"),
    (lambda d: d["trackers"][1].update(interval_s=0.2), "trackers[1].interval_s = 0.2 differs from trackers[0]'s"),
    (lambda d: d["trackers"][1].update(fov=3), "unknown key trackers[1].'fov'"),
    (lambda d: d["trackers"][0].update(name="a-1"), "trackers[0].name must be a name of letters"),
    (lambda d: d.update(tracker={"device": "sagitta"}), "either one [tracker] table or [[trackers]]"),
    (lambda d: d["spacecraft"].update(tracker_body_from_sensor_xyzw=[0, 0, 0, 1]),
     "give each head its own body_from_sensor_xyzw"),
    (lambda d: d.update(timeline=[{"t_s": 0.0, "event": "sun_in_fov", "duration_s": 1.0, "head": "c"}]),
     "head 'c' is not one of the scenario's tracker heads ['a', 'b']"),
    (lambda d: (d["links"].update(wheels="mem://w"), d["trackers"][1].update(link="wheels")),
     "trackers[1].link 'wheels' is a wheel link"),
])
def test_bad_heads_fail_with_a_line_naming_the_key(edit, expected):
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(_bad(edit))
    assert expected in str(info.value)
    assert "\n" not in str(info.value)


def test_a_two_head_scenario_survives_its_toml():
    import tomllib

    sc = scenario_from_dict(_two_heads(timeline=[{"t_s": 0.1, "event": "sun_in_fov", "duration_s": 1.0,
                                                  "head": "b"}]))
    again = scenario_from_dict(tomllib.loads(scenario_to_toml(sc)))
    assert again.heads == sc.heads and again.timeline == sc.timeline and again.links == sc.links


def _run(data: dict, frames: int) -> list:
    return Simulation(scenario_from_dict(data), keep_images=True).run(frames)


def test_adding_a_head_does_not_change_head_zero():
    """Head 0 of a [[trackers]] scenario renders what the single [tracker] did, whatever heads follow."""
    one = {"name": "one", "seed": 7, "duration_s": 0.3, "spacecraft": {"initial_attitude_xyzw": ORION},
           "tracker": {"device": "sagitta"}}
    alone = _run(one, 3)
    both = _run(_two_heads(), 3)
    for a, b in zip(alone, both, strict=True):
        assert np.array_equal(a.image, b.image) and np.array_equal(a.heads[0].image, b.image)
        assert a.output.quaternion_xyzw == b.output.quaternion_xyzw
        assert len(b.heads) == 2 and b.heads[0].output is b.output
    assert not np.array_equal(both[0].heads[1].image, both[0].image)  # b sees another sky, own noise


def test_each_head_sees_the_sky_through_its_own_mount():
    """Head b's solution differs from head a's by the hand-written mounts: sensor_a_from_sensor_b = R_x(-60)
    about the sensor's x (both mounts are rotations about body x), 60 deg apart, for every frame."""
    frames = _run(_two_heads(), 3)
    for f in frames:
        a, b = f.heads
        assert a.output.valid and b.output.valid
        assert a.error_arcsec < 60 and b.error_arcsec < 60  # each against its own truth
        a_from_b = Rotation.from_quat(a.output.quaternion_xyzw) * Rotation.from_quat(b.output.quaternion_xyzw).inv()
        expected = Rotation.from_quat([1.0, 0, 0, 0]).inv() * Rotation.from_quat(MOUNT_B)
        assert math.degrees(a_from_b.magnitude()) == pytest.approx(60.0, abs=0.02)
        assert (a_from_b * expected.inv()).magnitude() * 206264.8 < 60
        # and the truth of head b is the body's truth through its mount
        body = Rotation.from_quat(f.truth.body_from_icrf_xyzw)
        truth_b = Rotation.from_quat(MOUNT_B).inv() * body
        assert (Rotation.from_quat(b.sensor_from_icrf_xyzw) * truth_b.inv()).magnitude() < 1e-9


def test_sun_in_fov_on_one_head_blinds_that_head_only():
    data = _two_heads(timeline=[{"t_s": 0.05, "event": "sun_in_fov", "duration_s": 1.0, "head": "b"}])
    frames = _run(data, 3)
    assert frames[0].heads[1].output.valid  # before the event
    for f in frames[1:]:
        a, b = f.heads
        assert a.output.valid and a.blinded_by is None
        assert not b.output.valid and b.output.reason == "sun_in_fov" and b.blinded_by == "sun"


def test_sun_in_fov_without_a_head_blinds_every_head():
    data = _two_heads(timeline=[{"t_s": 0.05, "event": "sun_in_fov", "duration_s": 1.0}])
    for f in _run(data, 3)[1:]:
        assert all(not h.output.valid and h.output.reason == "sun_in_fov" for h in f.heads)


def test_each_head_is_occluded_by_the_spacecraft_on_its_own_lines_of_sight():
    """Head b sits 0.2 m under the +Y solar panel (a plate at z = 0, x in +-0.25 m, y in 0.35..1.35 m)
    and looks straight up (+Z body): the plate fills its field, so it sees no star; with its
    occlusion off it sees the sky. Head a, looking down, is not affected."""
    def heads(occlusion: bool) -> dict:
        return _two_heads(trackers=[
            {"name": "a", "link": "tracker"},
            {"name": "b", "body_from_sensor_xyzw": [0.0, 0.0, 0.0, 1.0], "position_m": [0.0, 0.85, -0.2],
             "occlusion": occlusion}])

    hidden, clear = _run(heads(True), 1)[0], _run(heads(False), 1)[0]
    assert hidden.heads[1].n_stars_in_view == 0 and not hidden.heads[1].output.valid
    assert clear.heads[1].n_stars_in_view > 10
    assert hidden.heads[0].n_stars_in_view == clear.heads[0].n_stars_in_view > 10
