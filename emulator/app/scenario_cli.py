"""``stemu validate`` and ``stemu catalog``: scenario checks and cache building."""

from __future__ import annotations

import argparse
from pathlib import Path

from emulator.sim.scenario import ScenarioError, load_scenario

__all__ = ["SCENARIO_DIR", "cli_catalog", "cli_validate", "resolve_scenario"]

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "scenarios"


def resolve_scenario(name_or_path: str) -> Path:
    """A scenario file path from a path or the name of a shipped scenario (``hold``)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = SCENARIO_DIR / f"{name_or_path}.toml"
    if shipped.is_file():
        return shipped
    known = sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
    raise ScenarioError(f"{name_or_path}: no such file or shipped scenario (shipped: {known})")


def cli_validate(args: argparse.Namespace) -> int:
    scenario = load_scenario(resolve_scenario(args.scenario))
    heads = (f"tracker {scenario.tracker.device} ({scenario.tracker.camera})" if not scenario.trackers else
             "tracker heads " + ", ".join(f"{h.name} {h.config.device} ({h.config.camera}) on {h.link}"
                                          for h in scenario.trackers))
    print(f"{scenario.source}: ok — {scenario.name}: {scenario.duration_s:g} s, {heads}, links {scenario.links}, "
          f"{len(scenario.timeline)} timeline events")
    return 0


def cli_catalog(args: argparse.Namespace) -> int:
    import catalog

    stars = catalog.load(mag_limit=args.mag_limit, epoch=args.epoch)
    print(f"{stars!r}; cache folder {catalog.cache_dir()}")
    return 0
