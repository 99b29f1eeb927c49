"""Scenario files: valid ones load into frozen dataclasses; bad ones name file, key and expectation."""

from __future__ import annotations

import dataclasses

import pytest

from emulator.sim.scenario import ScenarioError, load_scenario, scenario_from_dict


def _write(tmp_path, text: str):
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


def test_valid_file_loads_and_is_frozen(tmp_path):
    path = _write(tmp_path, """
name = "t"
seed = 7
duration_s = 3
[tracker]
device = "st16"
interval_s = 0.2
exposure_s = 0.1
[spacecraft]
initial_rate_deg_s = [0.1, 0, 0]
[links]
tracker = "mem://a"
[[timeline]]
t_s = 1.5
event = "tracker_reboot"
""")
    s = load_scenario(path)
    assert (s.seed, s.duration_s, s.tracker.device, s.tracker.interval_s) == (7, 3.0, "st16", 0.2)
    assert s.spacecraft.initial_rate_deg_s == (0.1, 0.0, 0.0)
    assert s.timeline[0].t_s == 1.5 and s.timeline[0].event == "tracker_reboot"
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.seed = 3  # type: ignore[misc]
    assert s.with_links({"tracker": "pty://"}).links == {"tracker": "pty://"}


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[tracker]\nintervl_s = 0.1\n", "unknown key tracker.'intervl_s'"),
        ("[tracker]\ninterval_s = 'fast'\n", "tracker.interval_s must be a number"),
        ("[tracker]\ndevice = 'astro-apx'\n", "tracker.device must be one of"),
        ("[[timeline]]\nt_s = -1\nevent = 'frame_drop'\n", "t_s must be >= 0"),
        ("[[timeline]]\nt_s = 1\nevent = 'explode'\n", "timeline event must be one of"),
        ("seed = true\n", "seed must be an integer"),
        ("duration_s = 0\n", "duration_s must be > 0"),
        ("[links]\ntracker = 5\n", "[links] must map names to URL strings"),
        ("this is not toml", "not valid TOML"),
    ],
)
def test_bad_files_name_file_key_and_expectation(tmp_path, text, needle):
    path = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(path) in str(info.value)
    assert needle in str(info.value)


def test_missing_file_is_a_scenario_error(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "absent.toml")


def test_exposure_longer_than_interval_is_rejected():
    with pytest.raises(ScenarioError, match="exposure_s"):
        scenario_from_dict({"name": "x", "tracker": {"interval_s": 0.1, "exposure_s": 0.2}})


@pytest.mark.parametrize(
    ("table", "needle"),
    [
        ({"windowed": 1}, "tracker.windowed must be a bool"),
        ({"search_interval": -1}, "tracker.search_interval must be an integer in [0, 100000] frames"),
        ({"search_interval": 2.5}, "tracker.search_interval must be an integer"),
        ({"max_windows": 0}, "tracker.max_windows must be an integer in [1, 1000]"),
        ({"max_window_px": 8}, "tracker.max_window_px must be an integer in [16, 4096] px"),
        ({"lost_after": 0}, "tracker.lost_after must be an integer in [1, 1000] frames"),
    ],
)
def test_bad_windowing_keys_name_the_key(table, needle):
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict({"name": "x", "tracker": table})
    assert needle in str(info.value)


def test_windowing_keys_reach_the_tracker():
    from emulator.sim.loop import Simulation

    s = scenario_from_dict({"name": "x", "duration_s": 0.3, "flight_computer": {"kind": "external"},
                            "tracker": {"windowed": False, "search_interval": 4, "max_windows": 7,
                                        "max_window_px": 64, "lost_after": 5}})
    cfg = Simulation(s).tracker.settings
    assert (cfg.windowed, cfg.search_interval, cfg.max_windows, cfg.max_window_px, cfg.lost_after) == (
        False, 4, 7, 64, 5)
    # unset: the camera preset's window cap (paper: 16) and the firmware's defaults
    d = Simulation(scenario_from_dict({"name": "y", "duration_s": 0.3, "flight_computer": {"kind": "external"}}))
    assert (d.tracker.settings.windowed, d.tracker.settings.search_interval, d.tracker.settings.max_windows,
            d.tracker.settings.max_window_px, d.tracker.settings.lost_after) == (True, 10, 16, 96, 3)
