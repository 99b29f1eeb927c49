"""Shared verifier: accepts the truth, rejects wrong attitudes; the probability formula."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import catalog
from emulator.camera import Camera
from emulator.starid import Verifier, false_match_probability, make_scene


@pytest.fixture(scope="session")
def stars():
    return catalog.load(mag_limit=6.0, epoch=2026.0)


@pytest.fixture(scope="session")
def camera():
    return Camera.preset("paper")


@pytest.fixture(scope="session")
def fast(stars, camera, tmp_path_factory):
    from emulator.starid import make_identifier
    return make_identifier("fast", stars, camera, cache=shared_cache(tmp_path_factory))


def shared_cache(tmp_path_factory):
    """One database cache for the whole session (the pattern hash takes seconds to build)."""
    path = tmp_path_factory.getbasetemp() / "starid-cache"
    path.mkdir(exist_ok=True)
    return path


def boresight_error_arcsec(solution, scene):
    c = np.clip(solution.boresight_icrf() @ scene.boresight_icrf(), -1.0, 1.0)
    return float(np.degrees(np.arccos(c)) * 3600.0)


def test_probability_is_binomial_tail_times_hypotheses():
    k, n, m, r, omega = 7, 10, 12, 2e-4, 0.04
    p = m * math.pi * r**2 / omega
    tail = sum(math.comb(8, j) * p**j * (1 - p) ** (8 - j) for j in range(5, 9))
    assert math.isclose(false_match_probability(k, n, m, r, omega, 1000.0, 2), 1000 * tail,
                        rel_tol=1e-9)
    assert false_match_probability(2, 10, 12, r, omega) == 1.0


def test_truth_accepted_and_refined(stars, camera):
    rng = np.random.default_rng(3)
    ver = Verifier(stars, camera)
    scene = make_scene(stars, camera, rng, noise_px=0.3, n_false=3)
    off = Rotation.from_rotvec([2e-4, -1e-4, 5e-4]) * scene.sensor_from_icrf
    v = camera.unproject(scene.xy)
    out = ver.verify(off.as_matrix(), v)
    assert out is not None
    assert np.all(scene.ids[out.obs] == stars.ids[out.rows])  # false stars never matched
    assert out.false_match_probability < 1e-10
    err = (out.sensor_from_icrf * scene.sensor_from_icrf.inv()).magnitude()
    assert err < (Rotation.from_rotvec([2e-4, -1e-4, 5e-4])).magnitude()


def test_wrong_attitudes_rejected(stars, camera):
    rng = np.random.default_rng(4)
    ver = Verifier(stars, camera)
    for _ in range(50):
        scene = make_scene(stars, camera, rng, noise_px=0.5)
        wrong = Rotation.random(random_state=rng).as_matrix()
        assert ver.verify(wrong, camera.unproject(scene.xy), n_hypotheses=1e4) is None
