"""The occlusion rays in one compiled call (emulator/world/ray_kernel.py): the same distances,
bit for bit, as NumPy's product and the ``mujoco`` binding's ``mj_multiRay``, and the hits of an
analytic ray-box test."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import emulator.world.spacecraft as spacecraft
from emulator.world import PanelBox, SensorMount, Spacecraft, SpacecraftConfig
from emulator.world.ray_kernel import RAY_ADDRESSES


def _craft() -> Spacecraft:
    panels = (PanelBox("wing", (0.0, 0.7, 0.15), (0.5, 0.5, 0.02)),
              PanelBox("boom", (0.3, 0.0, 0.4), (0.05, 0.05, 0.3)))
    mount = SensorMount("tracker", tuple(Rotation.from_euler("x", 100, degrees=True).as_quat()), (0.0, 0.1, 0.0))
    return Spacecraft(SpacecraftConfig(panels=panels, sensors=(mount,), gravity_gradient=False))


def test_the_compiled_casts_equal_the_numpy_and_binding_path(monkeypatch):
    assert RAY_ADDRESSES is not None
    sc = _craft()
    rng = np.random.default_rng(31)
    sc.ray_distances(np.array([[0.0, 0.0, 1.0]]))  # (the first cast makes the rays' data: the binding's path)
    assert sc._rays_rigid
    cases = []
    for k in range(400):
        n = 1 + k % 40  # one row (NumPy's vector-matrix product) and more (its matrix product)
        d = rng.normal(size=(n, 3)) * 10.0 ** rng.uniform(-2, 2, size=(n, 1))
        cases.append(d)
    cases += [c[:1] for c in cases[:40]]  # (single rays: many of them miss everything)
    fast = [sc.ray_distances(d).tobytes() for d in cases]
    fast_none = [sc.ray_distances_none(d)[1] for d in cases]
    monkeypatch.setattr(spacecraft, "RAY_ADDRESSES", None)
    slow = [sc.ray_distances(d).tobytes() for d in cases]
    slow_none = [sc.ray_distances_none(d)[1] for d in cases]
    assert fast == slow
    # "no ray hit" as the distances' maximum below zero says, on both paths
    assert fast_none == slow_none == [bool(np.frombuffer(b).max() < 0.0) for b in fast]
    assert any(fast_none) and not all(fast_none)
    assert sc.ray_distances_none(np.zeros((0, 3)))[1] is True
    hits = np.concatenate([np.frombuffer(b) for b in fast])
    assert 0.05 < (hits >= 0).mean() < 0.6  # both hits and misses


def test_the_compiled_casts_hit_what_the_box_geometry_says():
    sc = _craft()
    sc.occluded(np.array([[0.0, 0.0, 1.0]]))
    rng = np.random.default_rng(3)
    dirs = rng.normal(size=(2000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    blocked = sc.occluded(dirs)
    body = Rotation.from_euler("x", 100, degrees=True).apply(dirs)
    origin = np.array([0.0, 0.1, 0.0])
    truth = np.zeros(len(dirs), bool)
    for centre, half in (((0.0, 0.7, 0.15), (0.5, 0.5, 0.02)), ((0.3, 0.0, 0.4), (0.05, 0.05, 0.3))):
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (np.array(centre) - np.array(half) - origin) / body
            t2 = (np.array(centre) + np.array(half) - origin) / body
        tmin, tmax = np.nanmax(np.minimum(t1, t2), axis=1), np.nanmin(np.maximum(t1, t2), axis=1)
        truth |= tmax >= np.maximum(tmin, 0.0)
    assert 0.05 < truth.mean() < 0.6
    assert np.array_equal(blocked, truth)


def test_non_finite_directions_still_refused():
    sc = _craft()
    sc.occluded(np.array([[0.0, 0.0, 1.0]]))
    with pytest.raises(ValueError, match="directions must be an"), np.errstate(invalid="ignore"):
        sc.ray_distances(np.array([[0.0, np.inf, 1.0], [0.0, 0.0, 1.0]]))  # (inf x 0 in the product: NaN)
