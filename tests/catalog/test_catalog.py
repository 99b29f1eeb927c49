"""The navigation catalogue against published positions and the Hipparcos-2 file itself."""

from __future__ import annotations

import numpy as np
import pytest

import catalog
from catalog import CacheError, StarCatalog, parse_hip2, propagate_unit_vectors, radec_to_unit

ARCSEC = np.pi / 180 / 3600


def _raw_row(star_id: int):
    with open(catalog.catalog_file(), "rb") as fobj:
        raw = parse_hip2(fobj)
    i = int(np.flatnonzero(raw.hip == star_id)[0])
    return raw, i


def test_barnards_star_proper_motion_to_j2000():
    # Barnard's star (HIP 87937), the fastest proper motion in the sky (10.3 arcsec/yr).
    # Published ICRS position at epoch J2000 (SIMBAD/Wikipedia): 17h57m48.498s +04d41m36.21s.
    raw, i = _raw_row(87937)
    v = propagate_unit_vectors(
        raw.ra_rad[i : i + 1], raw.dec_rad[i : i + 1],
        raw.pm_ra_mas_yr[i : i + 1], raw.pm_dec_mas_yr[i : i + 1], 2000.0 - 1991.25,
    )[0]
    ra = np.deg2rad((17 + 57 / 60 + 48.498 / 3600) * 15)
    dec = np.deg2rad(4 + 41 / 60 + 36.21 / 3600)
    truth = radec_to_unit(np.array(ra), np.array(dec))
    err_arcsec = np.arccos(np.clip(v @ truth, -1, 1)) / ARCSEC
    moved = np.arccos(np.clip(v @ radec_to_unit(raw.ra_rad[i], raw.dec_rad[i]), -1, 1)) / ARCSEC
    assert moved == pytest.approx(10.36 * 8.75, rel=0.01)   # it really moved ~90 arcsec
    assert err_arcsec < 0.5


def test_load_cuts_on_magnitude_and_sorts_brightest_first(nav_catalog: StarCatalog):
    assert np.all(nav_catalog.mag <= 6.0)
    assert np.all(np.diff(nav_catalog.mag) >= 0)
    assert 4300 < len(nav_catalog) < 4600          # ~4560 stars have Hp <= 6 in Hipparcos-2
    norms = np.linalg.norm(nav_catalog.unit_icrf, axis=1)
    np.testing.assert_allclose(norms, 1.0, atol=1e-12)
    # Polaris (HIP 11767) is there, within a few arcsec of its J1991.25 place after 35 years.
    row = nav_catalog.index_of(11767)
    raw, i = _raw_row(11767)
    offset = np.arccos(nav_catalog.unit_icrf[row] @ radec_to_unit(raw.ra_rad[i], raw.dec_rad[i])) / ARCSEC
    expected = np.hypot(raw.pm_ra_mas_yr[i], raw.pm_dec_mas_yr[i]) / 1000 * (2026 - 1991.25)
    assert offset == pytest.approx(expected, rel=0.01)


def test_close_pairs_are_merged_with_summed_flux(nav_catalog: StarCatalog):
    # Alpha Centauri A (HIP 71683, Hp 0.14) and B (HIP 71681, Hp 1.24) are ~8 arcsec apart:
    # one blob to a star tracker. The merged entry keeps A's number and the combined flux.
    assert 71681 not in set(nav_catalog.ids.tolist())
    row = nav_catalog.index_of(71683)
    expected = catalog.combined_magnitude(np.array([0.1373, 1.2429]))
    assert nav_catalog.mag[row] == pytest.approx(expected, abs=1e-6)
    unmerged = catalog.load(mag_limit=6.0, epoch=2026.0, merge_separation_deg=0.0, cache=False)
    assert 71681 in set(unmerged.ids.tolist())
    assert len(unmerged) > len(nav_catalog)


def test_cache_round_trip_gives_identical_arrays(tmp_path):
    import catalog.loader as loader

    first = catalog.load(mag_limit=4.0, epoch=2030.0, cache=tmp_path)
    assert list(tmp_path.glob("nav-*.npz"))
    loader._MEMO.clear()
    second = catalog.load(mag_limit=4.0, epoch=2030.0, cache=tmp_path)
    np.testing.assert_array_equal(first.ids, second.ids)
    np.testing.assert_array_equal(first.unit_icrf, second.unit_icrf)
    assert second.source_hash == first.source_hash


def test_cache_folder_that_is_a_file_is_a_clear_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(CacheError, match="cannot create the cache folder"):
        catalog.cache_dir(blocker / "sub")


@pytest.mark.parametrize("kw", [{"mag_limit": float("nan")}, {"epoch": 3000.0}, {"merge_separation_deg": -1.0}])
def test_bad_parameters_name_the_parameter(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        catalog.load(**kw)


def test_corrupt_cache_file_is_rebuilt(tmp_path):
    import catalog.loader as loader

    catalog.load(mag_limit=3.0, cache=tmp_path)
    for f in tmp_path.glob("nav-*.npz"):
        f.write_bytes(b"garbage")
    loader._MEMO.clear()
    again = catalog.load(mag_limit=3.0, cache=tmp_path)
    assert len(again) > 100
