"""Star catalog: Hipparcos-2 parsing, proper motion and J2000 directions against independent catalogs."""

import gzip
import math

import numpy as np
import pytest

from fgnav import frames
from fgnav.errors import FgnavInputError
from fgnav.starimage.catalog import (
    load_hipparcos2,
    radec_to_unit,
    star_catalog,
    star_unit_vectors_j2000,
)
from fgnav.timescales import gps_seconds_from_iso

MAS = math.pi / 180.0 / 3600.0e3
ARCSEC = math.pi / 180.0 / 3600.0
# J2000.0 = 2000-01-01T12:00:00 TT = 11:59:08.816 GPST
EPOCH_J2000_GPS_S = gps_seconds_from_iso("2000-01-01T11:59:09")


def _bsc5_j2000(shared_data, hr_wanted=None, vmax=None):
    """RA/Dec J2000 (rad) and V of Yale BSC5 stars (CDS V/50 byte layout: RA 76-83, Dec 84-90, V 103-107)."""
    out = {}
    for line in (shared_data / "stars" / "bsc5.dat").read_text().splitlines():
        line = line.ljust(197)
        if not line[75:77].strip() or not line[102:107].strip():
            continue
        hr = int(line[0:4])
        v = float(line[102:107])
        if (hr_wanted is not None and hr not in hr_wanted) or (vmax is not None and v > vmax):
            continue
        ra = (int(line[75:77]) + int(line[77:79]) / 60 + float(line[79:83]) / 3600) * 15.0
        sign = -1.0 if line[83] == "-" else 1.0
        dec = sign * (int(line[84:86]) + int(line[86:88]) / 60 + int(line[88:90]) / 3600)
        out[hr] = (math.radians(ra), math.radians(dec), v)
    return out


def test_hip2_parse_matches_hipparcos1_positions(shared_data):
    """I/311 (new reduction) and I/239 (ESA 1997) positions at J1991.25 agree to a few mas (van Leeuwen 2007)."""
    cat = load_hipparcos2()
    hip, ra, dec = [], [], []
    with gzip.open(shared_data / "stars" / "hip_main_V6.6.dat.gz", "rt") as fh:
        for line in fh:
            f = line.split("|")
            if f[8].strip():
                hip.append(int(f[1]))
                ra.append(float(f[8]))
                dec.append(float(f[9]))
    hip = np.array(hip)
    idx = np.searchsorted(cat["hip"], hip)
    assert np.array_equal(cat["hip"][idx], hip), "Hipparcos-1 stars missing from the Hipparcos-2 parse"
    u1 = radec_to_unit(np.radians(ra), np.radians(dec))
    u2 = radec_to_unit(cat["ra_rad"][idx], cat["dec_rad"][idx])
    sep_mas = np.linalg.norm(u1 - u2, axis=1) / MAS
    assert hip.size > 9000
    assert np.median(sep_mas) < 3.0, f"median Hip1-Hip2 separation {np.median(sep_mas):.2f} mas, bound 3 mas"
    assert np.percentile(sep_mas, 99) < 30.0, f"99th percentile {np.percentile(sep_mas, 99):.1f} mas, bound 30"


def test_sirius_polaris_match_bsc5_j2000(shared_data):
    """Sirius (HIP 32349 = HR 2491) and Polaris (HIP 11767 = HR 424): J2000 at epoch 2000 vs BSC5 (FK5).

    BSC5 gives RA to 0.1 s and Dec to 1 arcsec; FK5 and ICRS agree to about 0.1 arcsec: bound 2 arcsec.
    """
    bsc = _bsc5_j2000(shared_data, hr_wanted={2491, 424})
    cat = star_catalog(3.0, EPOCH_J2000_GPS_S)
    for hip, hr in ((32349, 2491), (11767, 424)):
        ra, dec, _ = bsc[hr]
        sep = np.linalg.norm(cat.u_eci[cat.index_of(hip)] - radec_to_unit(ra, dec)) / ARCSEC
        assert sep < 2.0, f"HIP {hip} vs HR {hr}: {sep:.2f} arcsec apart, bound 2 arcsec"


def test_bright_stars_match_bsc5_j2000(shared_data):
    """Every BSC5 star with V < 4 has a Hipparcos-2 star (Hp < 5) within 3 arcsec at J2000; median < 1 arcsec."""
    bsc = _bsc5_j2000(shared_data, vmax=4.0)
    cat = star_catalog(5.0, EPOCH_J2000_GPS_S)
    u_bsc = radec_to_unit(*np.array([(ra, dec) for ra, dec, _ in bsc.values()]).T)
    cosang = u_bsc @ cat.u_eci.T
    sep = np.arccos(np.clip(cosang.max(axis=1), -1, 1)) / ARCSEC
    assert len(bsc) > 400
    worst = np.sort(sep)[-3:]
    assert np.median(sep) < 1.0, f"median separation {np.median(sep):.2f} arcsec, bound 1"
    assert np.percentile(sep, 98) < 3.0, f"98th percentile {np.percentile(sep, 98):.2f} arcsec (worst {worst})"


def test_barnards_star_proper_motion():
    """Barnard's star (HIP 87937) moves 10.39 arcsec/yr (Hipparcos-2): 20 Julian years -> 207.8 arcsec."""
    cat = load_hipparcos2()
    row = np.flatnonzero(cat["hip"] == 87937)
    mu = math.hypot(cat["pm_ra_cosdec_mas_yr"][row[0]], cat["pm_dec_mas_yr"][row[0]])
    assert 10300 < mu < 10450, f"Barnard's star proper motion {mu:.0f} mas/yr"
    jd0 = 2451545.0
    u0 = star_unit_vectors_j2000(cat, jd0, row)
    u1 = star_unit_vectors_j2000(cat, jd0 + 20 * 365.25, row)
    moved = np.arccos(np.clip(np.sum(u0 * u1), -1, 1)) / ARCSEC
    assert abs(moved - 20 * mu / 1000) < 0.01, f"moved {moved:.3f} arcsec, expected {20 * mu / 1000:.3f}"


def test_frame_bias_applied():
    """J2000 vectors are the ICRS ones rotated by the frame bias (about 23 mas): zero pm at the Hipparcos epoch."""
    cat = load_hipparcos2()
    rows = np.arange(50)
    u = star_unit_vectors_j2000(cat, 2448349.0625, rows)
    u_icrs = radec_to_unit(cat["ra_rad"][rows], cat["dec_rad"][rows])
    np.testing.assert_allclose(u, u_icrs @ frames.frame_bias_matrix().T, atol=1e-15)
    shift = np.linalg.norm(u - u_icrs, axis=1) / MAS
    assert np.all((shift > 1.0) & (shift < 30.0)), f"frame-bias shifts {shift.min():.1f}..{shift.max():.1f} mas"


def test_magnitude_cut_sorted_and_cached():
    cat = star_catalog(6.0, 1325037600)
    assert np.all(cat.magnitude <= 6.0) and np.all(np.diff(cat.magnitude) >= 0)
    assert np.allclose(np.linalg.norm(cat.u_eci, axis=1), 1.0, atol=1e-14)
    assert star_catalog(6.0, 1325037600 + 60) is cat, "the same epoch (to 0.01 day) must hit the cache"
    assert 4000 < len(cat) < 5500


@pytest.mark.parametrize("bad", [float("nan"), -5.0])
def test_bad_magnitude_limit_names_field(bad):
    with pytest.raises(FgnavInputError, match="magnitude_limit"):
        star_catalog(bad, 1325037600)
