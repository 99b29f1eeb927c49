"""Registry, Solution and input sanitising."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import catalog
import emulator.starid as starid
from emulator.camera import Camera
from emulator.starid import Solution, identifier_names, make_identifier, sanitize_observations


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


def test_public_names():
    for name in starid.__all__:
        assert hasattr(starid, name)


def test_unknown_identifier_lists_known(stars, camera):
    with pytest.raises(ValueError, match="fast"):
        make_identifier("nope", stars, camera)
    assert {"fast", "tracking", "improved-lpt", "lpt", "triangle"} <= set(identifier_names())


def test_solution_quaternion_scalar_last_positive():
    r = Rotation.from_quat([0.1, 0.2, 0.3, -0.9])
    sol = Solution.build(r, [[0, 5]], [0.0], np.eye(3), 0.0, "x", 1)
    assert sol.quaternion[3] >= 0
    assert np.allclose(Rotation.from_quat(sol.quaternion).as_matrix(), r.as_matrix())
    assert sol.matches.shape == (1, 2) and sol.matches.dtype == np.int64


def test_sanitize_drops_nan_outside_duplicates():
    xy = np.array([[10, 10], [np.nan, 3], [2000, 5], [10.01, 10], [500, 500], [-0.6, 3]])
    idx, pts, br = sanitize_observations(xy, np.arange(6.0)[::-1], 1024, 1024)
    assert idx.tolist() == [0, 4]
    assert br.tolist() == [5.0, 1.0]


@pytest.mark.parametrize("xy", [np.zeros((3, 3)), np.zeros(4), [["a", "b"]]])
def test_sanitize_malformed_raises(xy):
    with pytest.raises(ValueError, match="xy"):
        sanitize_observations(xy, None, 100, 100)


def test_sanitize_brightness_length_raises():
    with pytest.raises(ValueError, match="brightness"):
        sanitize_observations(np.zeros((3, 2)), np.zeros(2), 100, 100)
