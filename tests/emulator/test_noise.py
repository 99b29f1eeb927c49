"""The background noise field drawn ahead on a worker thread: bit-identical to drawing it now."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from emulator.noise import SEED_BOUND, NoiseField, peek_seed

SHAPE = (96, 128)


def _reference(seed: int, sigma: np.ndarray, ceiling: np.ndarray | None = None) -> np.ndarray:
    """The field as the renderer drew it before the worker existed (on this thread)."""
    out = np.empty(SHAPE, np.float32)
    cv2.setRNGSeed(seed)
    cv2.randn(out, 0.0, 1.0)
    out *= sigma
    return out if ceiling is None else np.minimum(out, ceiling)


def test_peek_seed_does_not_advance_the_generator():
    rng = np.random.default_rng(7)
    twin = np.random.default_rng(7)
    assert peek_seed(rng) == peek_seed(rng) == int(twin.integers(0, SEED_BOUND))
    assert int(rng.integers(0, SEED_BOUND)) == peek_seed(np.random.default_rng(7))


def test_prefetched_fields_equal_synchronous_draws():
    sigma = np.random.default_rng(1).uniform(2, 9, SHAPE).astype(np.float32)
    field = NoiseField(SHAPE)
    seeds = [11, 12, 13, 14]
    got = [field.take(seeds[0], sigma).copy()]
    for s in seeds[1:]:
        field.prefetch(s, sigma)
        got.append(field.take(s, sigma).copy())
    assert (field.prefetched, field.synchronous) == (3, 1)
    for s, g in zip(seeds, got, strict=True):
        assert np.array_equal(g, _reference(s, sigma))
    assert not np.array_equal(got[0], got[1])  # fresh noise every frame


def test_wrong_seed_or_new_maps_fall_back_to_the_exact_field():
    rng = np.random.default_rng(2)
    sigma = rng.uniform(2, 9, SHAPE).astype(np.float32)
    sigma2 = sigma * np.float32(1.5)
    ceiling = rng.uniform(5, 20, SHAPE).astype(np.float32)
    field = NoiseField(SHAPE)
    field.prefetch(21, sigma)
    assert np.array_equal(field.take(22, sigma), _reference(22, sigma))  # another seed: drawn now
    field.prefetch(23, sigma)
    assert np.array_equal(field.take(23, sigma2, ceiling), _reference(23, sigma2, ceiling))  # maps moved
    assert (field.prefetched, field.rescaled, field.synchronous) == (0, 1, 1)


def test_a_taken_field_is_not_overwritten_by_the_next_prefetch():
    sigma = np.ones(SHAPE, np.float32)
    field = NoiseField(SHAPE)
    first = field.take(31, sigma)
    kept = first.copy()
    field.prefetch(32, sigma)
    second = field.take(32, sigma)
    assert np.array_equal(first, kept) and second is not first


@pytest.mark.parametrize("scenario", ["hold", "slew"])
def test_simulated_frames_do_not_depend_on_the_prefetch(scenario):
    """Frames of a scenario equal frames rendered with every field drawn synchronously."""
    from pathlib import Path

    from emulator.loop import Simulation
    from emulator.scenario import load_scenario

    sc = load_scenario(Path(__file__).resolve().parents[2] / "scenarios" / f"{scenario}.toml")
    a, b = Simulation(sc, keep_images=True), Simulation(sc, keep_images=True)
    b.renderer._field.background = False  # never prefetch: every field is drawn on this thread
    for _ in range(4):
        fa, fb = a.step_frame(), b.step_frame()
        assert np.array_equal(fa.image, fb.image)
        assert fa.output == fb.output
    assert a.renderer._field.prefetched + a.renderer._field.rescaled >= 3 and b.renderer._field.synchronous == 4
