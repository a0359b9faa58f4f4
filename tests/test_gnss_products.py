"""Precise products (ANTEX, CODE DCB, RINEX clock), GPS yaw attitude and the precise code model, against
the product files' own text, closed forms and the measured GRACE-B facts."""

from __future__ import annotations

import datetime as dt
import gzip
import importlib.util
import logging
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from fgnav.constants import GM_WGS84, SPEED_OF_LIGHT
from fgnav.errors import FgnavInputError
from fgnav.frames import EarthOrientation
from fgnav.gnss.antex import read_antex
from fgnav.gnss.code_model import elevation, precise_transmit_states
from fgnav.gnss.dcb import read_dcb
from fgnav.gnss.geometry import predict_pseudorange
from fgnav.gnss.products import SatelliteProducts
from fgnav.gnss.rinex_clock import ClockTable, read_rinex_clock
from fgnav.gnss.satellite_attitude import gps_nominal_attitude
from fgnav.gnss.sp3 import PreciseEphemeris, read_sp3

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
PRODUCTS = DATA / "gnss" / "products"
GRACE = DATA / "leo" / "grace_b_2010-07-27"
GPS_ORIGIN = dt.datetime(1980, 1, 6)
DAY_GPS_S = int((dt.datetime(2010, 7, 27) - GPS_ORIGIN).total_seconds())
needs_products = pytest.mark.skipif(not PRODUCTS.is_dir(), reason=f"shared products not found at {PRODUCTS}")
needs_grace = pytest.mark.skipif(not (GRACE.is_dir() and PRODUCTS.is_dir()),
                                 reason=f"shared GRACE-B data not found at {GRACE}")


# ---------------------------------------------------------------- ANTEX

def _antex_text_offsets(serial: str, day: tuple[int, int, int]) -> tuple[str, list[float]]:
    """Block type and L1 NORTH / EAST / UP (mm) of the antenna ``serial`` valid on ``day``, from the raw lines."""
    lines = gzip.decompress((PRODUCTS / "igs05.atx.gz").read_bytes()).decode("ascii").splitlines()
    block: list[str] = []
    for line in lines:
        if line[60:].startswith("START OF ANTENNA"):
            block = []
        block.append(line)
        if not line[60:].startswith("END OF ANTENNA") or not block[1][20:23] == serial:
            continue
        start = next(tuple(int(v) for v in b.split()[:3]) for b in block if b[60:].startswith("VALID FROM"))
        until = [tuple(int(v) for v in b.split()[:3]) for b in block if b[60:].startswith("VALID UNTIL")]
        if start <= day and (not until or day <= until[0]):
            neu = next(b for b in block if b[60:].startswith("NORTH / EAST / UP"))
            return block[1][:20].strip(), [float(v) for v in neu[:60].split()]
    raise AssertionError(f"{serial} not found in the ANTEX text")


@needs_products
@pytest.mark.parametrize("prn", [3, 23])
def test_satellite_pco_matches_antex_text(prn):
    """G03 (Block IIA, SVN 33) and G23 (Block IIR-B, SVN 60) on 2010-07-27, as written in igs05.atx."""
    antex = read_antex(PRODUCTS / "igs05.atx.gz")
    block, neu_mm = _antex_text_offsets(f"G{prn:02d}", (2010, 7, 27))
    entry = antex.satellite_entry(prn, DAY_GPS_S + 43200)
    assert entry.antenna_type == block
    np.testing.assert_allclose(antex.satellite_pco(prn, DAY_GPS_S + 43200, "G01"), np.array(neu_mm) * 1e-3,
                               atol=1e-12)


@needs_products
def test_satellite_z_offsets_by_block():
    """IGS05 z-offsets of the GPS constellation on 2010-07-27: 0.6-2.7 m, Block IIA above 2 m, IIR below 1.4 m."""
    antex = read_antex(PRODUCTS / "igs05.atx.gz")
    for prn in range(1, 33):
        entry = antex.satellite_entry(prn, DAY_GPS_S)
        z = entry.pco_m["G01"][2]
        assert 0.6 <= z <= 2.7, f"G{prn:02d} z-offset {z} m outside 0.6-2.7 m"
        if entry.antenna_type == "BLOCK IIA":
            assert z > 2.0, f"G{prn:02d} IIA z {z}"
        if entry.antenna_type.startswith("BLOCK IIR"):
            assert z < 1.4, f"G{prn:02d} IIR z {z}"


@needs_products
def test_satellite_pco_follows_the_validity_dates():
    """PRN 01 was SVN 32 (IIA, z 2.201 m) until 2008-10-16 and SVN 49 (IIR-M, z 0.700 m) from 2009-03-24."""
    antex = read_antex(PRODUCTS / "igs05.atx.gz")
    t_2005 = (dt.datetime(2005, 1, 1) - GPS_ORIGIN).total_seconds()
    assert antex.satellite_entry(1, t_2005).svn == "G032"
    assert antex.satellite_pco(1, t_2005)[2] == pytest.approx(2.201)
    assert antex.satellite_entry(1, DAY_GPS_S).svn == "G049"
    assert antex.satellite_pco(1, DAY_GPS_S)[2] == pytest.approx(0.700)


@needs_products
def test_prn_without_valid_antenna_is_refused():
    antex = read_antex(PRODUCTS / "igs05.atx.gz")
    with pytest.raises(FgnavInputError, match=r"igs05\.atx\.gz.*G33.*2010-07-27"):
        antex.satellite_pco(33, DAY_GPS_S)
    # PRN 01 had no satellite between SVN 37 (until 2009-01-06) and SVN 49 (from 2009-03-24).
    with pytest.raises(FgnavInputError, match=r"G01.*2009-02-01"):
        antex.satellite_pco(1, (dt.datetime(2009, 2, 1) - GPS_ORIGIN).total_seconds())


@needs_products
def test_receiver_pco_from_antex():
    """AOAD/M_T (radome NONE) L1 offset as in the file: north 0.60, east -0.46, up 91.24 mm."""
    antex = read_antex(PRODUCTS / "igs05.atx.gz")
    np.testing.assert_allclose(antex.receiver_pco("AOAD/M_T", "G01"), [0.60e-3, -0.46e-3, 91.24e-3], atol=1e-9)


def test_bad_antex_refused(tmp_path):
    bad = tmp_path / "bad.atx"
    bad.write_text("     1.4            M" + " " * 40 + "ANTEX VERSION / SYST\n"
                   + " " * 60 + "START OF ANTENNA\n"
                   + "BLOCK IIA           G01                 G032      1992-079A TYPE / SERIAL NO\n"
                   + "  1992    xx    22     0     0    0.0000000                 VALID FROM\n")
    with pytest.raises(FgnavInputError, match=r"bad\.atx: line 4: field VALID FROM"):
        read_antex(bad)
    other = tmp_path / "other.atx"
    other.write_text("not an antex file\n")
    with pytest.raises(FgnavInputError, match=r"other\.atx: line 1"):
        read_antex(other)


# ---------------------------------------------------------------- DCB

def _dcb_text_value(path: Path, name: str) -> float:
    for line in path.read_text().splitlines():
        if line.startswith(name + " "):
            return float(line.split()[-2])
    raise AssertionError(name)


@needs_products
def test_p1c1_biases_match_the_text():
    biases = read_dcb(PRODUCTS / "P1C1_2010-07.DCB")
    assert biases.kind == "P1-C1"
    for prn in (1, 10, 23):
        ns = _dcb_text_value(PRODUCTS / "P1C1_2010-07.DCB", f"G{prn:02d}")
        assert biases.bias_m(prn) == pytest.approx(ns * 1e-9 * SPEED_OF_LIGHT, rel=1e-12)
    # The largest satellite P1-C1 bias of the month: G10, -2.434 ns = -0.730 m (the issue: up to 1.2 m).
    assert biases.bias_m(10) == pytest.approx(-0.7297, abs=1e-4)
    assert np.nanmax(np.abs(biases.biases_m(np.arange(1, 33)))) < 1.2
    assert np.isnan(biases.bias_m(40))


@needs_products
def test_p1p2_biases_and_stations_match_the_text():
    path = PRODUCTS / "P1P2_2010-07.DCB"
    biases = read_dcb(path)
    assert biases.kind == "P1-P2"
    assert biases.bias_ns(25) == pytest.approx(_dcb_text_value(path, "G25"))
    assert biases.stations["G ABMF 97103M001"] == (-12.572, 0.088)
    assert len(biases.satellites) >= 32


def test_dcb_old_style_prn_and_bad_value(tmp_path):
    path = tmp_path / "P1C1.DCB"
    head = "DIFFERENTIAL (P1-C1) CODE BIASES FOR SATELLITES AND RECEIVERS:\n\nPRN / STATION NAME\n" \
           "***   ****************    *****.***   *****.***\n"
    path.write_text(head + " 07                           1.064       0.005\n")
    assert read_dcb(path).bias_ns(7) == 1.064
    path.write_text(head + "G07                           1.0x4       0.005\n")
    with pytest.raises(FgnavInputError, match=r"P1C1\.DCB: line 5: field bias/rms"):
        read_dcb(path)


# ---------------------------------------------------------------- RINEX clock

def _write_rinex_clock(path: Path, times_gps_s, prns, bias_s, receiver: bool = True) -> None:
    out = [f"{'3.00':>9}{'':11}{'C':<20}{'G':<20}RINEX VERSION / TYPE",
           f"{'   GPS':<60}TIME SYSTEM ID", f"{'':60}END OF HEADER"]
    for k, t in enumerate(times_gps_s):
        stamp = GPS_ORIGIN + dt.timedelta(seconds=float(t))
        date = f"{stamp.year:4d} {stamp.month:02d} {stamp.day:02d} {stamp.hour:02d} {stamp.minute:02d} " \
               f"{stamp.second:9.6f}"
        if receiver and k == 0:
            out.append(f"AR ALGO {date}  1   {1.5e-7:19.12E}")
        for j, prn in enumerate(prns):
            if np.isfinite(bias_s[k, j]):
                if j == 0:  # a four-value record continues on the next line
                    out.append(f"AS G{prn:02d}  {date}  4   {bias_s[k, j]:19.12E} {1e-10:19.12E}")
                    out.append(f"{1e-12:19.12E} {1e-13:19.12E}")
                else:
                    out.append(f"AS G{prn:02d}  {date}  2   {bias_s[k, j]:19.12E} {1e-10:19.12E}")
    path.write_text("\n".join(out) + "\n")


@pytest.fixture(scope="module")
def sp3_clocks():
    path = DATA / "gnss" / "precise" / "igs15904.sp3"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    return read_sp3(path)


def test_rinex_clock_round_trip_and_linear_interpolation(tmp_path, sp3_clocks):
    """Records written from IGS SP3 clocks read back exactly; midpoints are the mean of their neighbours."""
    eph = sp3_clocks
    cols = np.flatnonzero(np.all(np.isfinite(eph.clock_s), axis=0))[[0, 4, 9]]
    prns = eph.prn[cols]
    bias = eph.clock_s[:, cols].copy()
    bias[40:43, 1] = np.nan  # a 3-record gap in the second satellite
    path = tmp_path / "igs.clk"
    _write_rinex_clock(path, eph.time_gps_s, prns, bias)
    table = read_rinex_clock(path)
    assert set(table.receivers) == {"ALGO"} and table.receivers["ALGO"][1][0] == pytest.approx(1.5e-7)
    t = eph.time_gps_s.astype(float)
    for j, prn in enumerate(prns):
        ok = np.isfinite(bias[:, j])
        np.testing.assert_allclose(table.sat_clock(prn, t[ok]), bias[ok, j], rtol=1e-11, atol=1e-18)
    mid = 0.5 * (t[10] + t[11])
    assert table.sat_clock(prns[0], mid) == pytest.approx(0.5 * (bias[10, 0] + bias[11, 0]), rel=1e-11)
    assert np.isnan(table.sat_clock(prns[1], 0.5 * (t[40] + t[41])))  # inside the gap
    assert np.isnan(table.sat_clock(prns[0], t[0] - 1.0)) and np.isnan(table.sat_clock(prns[0], t[-1] + 1.0))
    assert np.isnan(table.sat_clock(31 if 31 not in prns else 30, mid))
    back = ClockTable.from_datasets(table.to_datasets())
    np.testing.assert_array_equal(back.sat_clock(prns[2], t), table.sat_clock(prns[2], t))


def test_linear_clock_as_good_as_lagrange(tmp_path, sp3_clocks):
    """15-min IGS clocks: linear interpolation differs from the cubic Lagrange of PreciseEphemeris by a few
    cm (the issue measured about 5 cm on the GRACE-B day)."""
    eph = sp3_clocks
    path = tmp_path / "igs.clk"
    _write_rinex_clock(path, eph.time_gps_s, eph.prn, eph.clock_s, receiver=False)
    table = read_rinex_clock(path)
    t = eph.time_gps_s[0] + np.arange(3600.0, 80000.0, 450.0)[1::2]  # midpoints, where the methods differ most
    prn = np.repeat(eph.prn, t.size)
    tq = np.tile(t, eph.prn.size)
    _, _, lagrange, _ = eph.sat_state_ecef(prn, int(eph.time_gps_s[0]), tq - eph.time_gps_s[0], relativity=False)
    diff_m = SPEED_OF_LIGHT * (table.sat_clock(prn, tq) - lagrange)
    diff_m = diff_m[np.isfinite(diff_m)]
    assert diff_m.size > 1000
    rms = float(np.sqrt(np.mean(diff_m**2)))
    assert rms < 0.05, f"linear vs Lagrange clock rms {rms:.3f} m, bound 0.05 m"


def test_bad_rinex_clock_refused(tmp_path):
    path = tmp_path / "bad.clk"
    path.write_text(f"{'3.00':>9}{'':11}{'C':<20}{'G':<20}RINEX VERSION / TYPE\n{'':60}END OF HEADER\n"
                    "AS G01  2010 07 27 00 00  0.000000  2   1.0E-04x 1.0E-10\n")
    with pytest.raises(FgnavInputError, match=r"bad\.clk: line 3: field clock record"):
        read_rinex_clock(path)
    path.write_text("     2.20           OBSERVATION DATA    G                   RINEX VERSION / TYPE\n")
    with pytest.raises(FgnavInputError, match=r"bad\.clk: line 1: not a RINEX clock file"):
        read_rinex_clock(path)


# ---------------------------------------------------------------- attitude and products

def test_nominal_attitude_analytic_case():
    """Satellite on +x, Sun far along +y: e_z = -x, e_y = -z, e_x = +y (the Sun in the +x half plane)."""
    rot = gps_nominal_attitude([26.56e6, 0.0, 0.0], [0.0, 1.496e11, 0.0])[0]
    np.testing.assert_allclose(rot, [[0, 0, -1], [1, 0, 0], [0, -1, 0]], atol=2e-4)


def test_nominal_attitude_is_a_rotation_with_the_sun_in_x_z():
    rng = np.random.default_rng(3)
    r_sat = rng.normal(size=(50, 3)) * 2.6e7
    r_sun = rng.normal(size=(50, 3)) * 1.5e11
    rot = gps_nominal_attitude(r_sat, r_sun)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", rot, rot), np.broadcast_to(np.eye(3), (50, 3, 3)),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    to_sun = r_sun - r_sat
    assert np.all(np.einsum("ni,ni->n", rot[:, :, 0], to_sun) > 0)
    np.testing.assert_allclose(np.einsum("ni,ni->n", rot[:, :, 1], to_sun) / np.linalg.norm(to_sun, axis=1), 0,
                               atol=1e-12)


def _products(prn, l1, l2) -> SatelliteProducts:
    prn = np.atleast_1d(prn)
    l1, l2 = np.atleast_2d(l1).astype(float), np.atleast_2d(l2).astype(float)
    return SatelliteProducts(prn, l1, l2, 2.545727780163160 * l1 - 1.545727780163160 * l2,
                             np.full(prn.size, np.nan), np.full(prn.size, np.nan), ("test",))


def test_iono_free_pco_coefficients_and_lookup(tmp_path):
    """The published GPS iono-free factors 2.5457 and -1.5457 (f1^2/(f1^2-f2^2), -f2^2/(f1^2-f2^2))."""
    from fgnav.gnss.antex import AntennaEntry, Antex
    entry = AntennaEntry("BLOCK IIA", "G05", "G035", -np.inf, np.inf,
                         {"G01": np.array([0.279, 0.0, 2.0]), "G02": np.array([0.279, 0.0, 2.1])})
    built = SatelliteProducts.build([5], DAY_GPS_S, Antex(tmp_path / "t.atx", [entry]))
    assert built.pco_if[0, 2] == pytest.approx(2.5457 * 2.0 - 1.5457 * 2.1, abs=1e-3)
    assert built.pco_if[0, 0] == pytest.approx(0.279, abs=1e-12)
    assert np.all(np.isnan(built.pco_if_for([5, 7])[1]))
    assert np.isnan(built.p1c1_for([5])[0])


def test_apc_offset_points_to_the_earth():
    """A pure +z PCO of 2 m on a satellite at +x moves the phase centre 2 m toward the Earth's centre."""
    products = _products(3, [0.0, 0.0, 2.0], [0.0, 0.0, 2.0])
    off = products.apc_offset_ecef([3], [[26.56e6, 0.0, 0.0]], [[0.0, 1.496e11, 0.0]])
    np.testing.assert_allclose(off, [[-2.0, 0.0, 0.0]], atol=1e-9)


def test_products_without_antex_warn_and_round_trip_through_hdf5(tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="fgnav.gnss.products"):
        built = SatelliteProducts.build([3, 1, 3], DAY_GPS_S)
    assert "no ANTEX" in caplog.text
    np.testing.assert_array_equal(built.prn, [1, 3])
    assert not built.pco_if.any()
    with h5py.File(tmp_path / "p.h5", "w") as h5:
        for name, value in built.to_datasets().items():
            h5.create_dataset(name, data=value)
    with h5py.File(tmp_path / "p.h5", "r") as h5:
        back = SatelliteProducts.from_datasets({k: v[()] for k, v in h5.items()})
    assert back.source == built.source
    np.testing.assert_array_equal(back.pco_if, built.pco_if)
    np.testing.assert_array_equal(back.prn, built.prn)


@needs_products
def test_products_from_the_shared_files():
    built = SatelliteProducts.build(np.arange(1, 33), DAY_GPS_S, read_antex(PRODUCTS / "igs05.atx.gz"),
                                    read_dcb(PRODUCTS / "P1C1_2010-07.DCB"), read_dcb(PRODUCTS / "P1P2_2010-07.DCB"))
    # IGS05 GPS offsets are equal on L1 and L2, so the iono-free offset is the same.
    np.testing.assert_allclose(built.pco_if, built.pco_l1, atol=1e-12)
    assert built.p1c1_for([1])[0] == pytest.approx(1.419e-9 * SPEED_OF_LIGHT)
    assert built.p1p2_for([25])[0] == pytest.approx(-8.778e-9 * SPEED_OF_LIGHT)


# ---------------------------------------------------------------- code model

class _FixedSatellite:
    """A satellite source holding one PRN at a fixed Earth-fixed position with a zero clock."""

    def __init__(self, r_ecef):
        self.r_ecef = np.asarray(r_ecef, dtype=float)

    def sat_state_ecef(self, prn, epoch_gps_s, t, **_):
        n = np.size(t)
        return np.tile(self.r_ecef, (n, 1)), np.zeros((n, 3)), np.zeros(n), np.zeros(n)


@pytest.fixture(scope="module")
def earth():
    return EarthOrientation(DAY_GPS_S, -60.0, 200.0)


def _receiver_on_x(earth, t, radius):
    return np.einsum("nij,j->ni", earth.r_itrf_to_j2000(t), [radius, 0.0, 0.0])


def test_pco_along_z_shortens_the_range_by_its_length(earth):
    """Satellite and receiver on the Earth-fixed x axis: a 2.5 m z-offset (toward the Earth) shortens the
    range by 2.5 m (to the light-time neglect, < 1e-4 m); Shapiro matches the collinear closed form
    (2 GM/c^2) ln(r_s/r_r)."""
    t = np.array([0.0, 60.0, 120.0])
    r_rx = _receiver_on_x(earth, t, 6.85e6)
    source = _FixedSatellite([26.56e6, 0.0, 0.0])
    plain = precise_transmit_states(source, earth, DAY_GPS_S, t, 7, r_rx, None)
    moved = precise_transmit_states(source, earth, DAY_GPS_S, t, 7, r_rx, _products(7, [0, 0, 2.5], [0, 0, 2.5]))
    rho_plain, _, los = predict_pseudorange(r_rx, np.zeros(3), 0.0, 0.0, plain)
    rho_moved, _, _ = predict_pseudorange(r_rx, np.zeros(3), 0.0, 0.0, moved)
    np.testing.assert_allclose(rho_moved - rho_plain, -2.5, atol=1e-4)
    r_s = np.linalg.norm(plain.sat_pos_eci, axis=1)
    closed = 2.0 * GM_WGS84 / SPEED_OF_LIGHT**2 * np.log(r_s / 6.85e6)
    np.testing.assert_allclose(plain.path_delay_m, closed, atol=1e-6)
    assert closed[0] == pytest.approx(0.0120, abs=2e-4)  # 12.0 mm at the zenith of a 470 km LEO
    np.testing.assert_allclose(np.degrees(elevation(r_rx, los)), 90.0, atol=0.01)


def test_default_path_delay_leaves_the_range_unchanged(earth):
    """Without the precise model path_delay_m is zero and predict_pseudorange is the geometric range."""
    from fgnav.gnss.geometry import transmit_states_eci
    t = np.array([0.0])
    r_rx = _receiver_on_x(earth, t, 6.85e6)
    sats = transmit_states_eci(_FixedSatellite([26.56e6, 0.0, 0.0]), earth, DAY_GPS_S, t, 7, r_rx)
    assert np.all(sats.path_delay_m == 0.0)
    rho, _, _ = predict_pseudorange(r_rx, np.zeros(3), 0.0, 0.0, sats)
    assert rho[0] == np.linalg.norm(sats.sat_pos_eci[0] - r_rx[0])
    assert sats.subset(np.array([0])).path_delay_m.shape == (1,)


def test_elevation_of_known_directions():
    r = np.array([[7.0e6, 0.0, 0.0]] * 3)
    los = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [np.cos(np.radians(60)), np.sin(np.radians(60)), 0.0]])
    np.testing.assert_allclose(np.degrees(elevation(r, los)), [90.0, 0.0, 30.0], atol=1e-9)


def test_sp3_relativity_matches_the_kepler_closed_form():
    """An eccentric GPS-like orbit (a 26,560 km, e 0.015) tabulated every 15 min: the relativistic clock
    term added by PreciseEphemeris equals -2 sqrt(GM a) e sin E / c^2, up to 10.3 m of range."""
    a, e = 26.56e6, 0.015
    n = np.sqrt(GM_WGS84 / a**3)

    def kepler(t):
        mean = n * t
        ecc = mean.copy()
        for _ in range(30):
            ecc = mean + e * np.sin(ecc)
        return ecc

    t_nodes = np.arange(0.0, 86400.0 + 1.0, 900.0)
    ecc = kepler(t_nodes)
    pos = np.stack([a * (np.cos(ecc) - e), a * np.sqrt(1 - e * e) * np.sin(ecc), 0 * ecc], 1)[:, None, :]
    eph = PreciseEphemeris({"time_gps_s": (DAY_GPS_S + t_nodes).astype(np.int64), "prn": np.array([9]),
                            "pos_ecef": pos, "clock_s": np.zeros((t_nodes.size, 1))})
    t = np.arange(7200.0, 79200.0, 333.0)
    _, _, clock, _ = eph.sat_state_ecef(9, DAY_GPS_S, t)
    expected = -2.0 * np.sqrt(GM_WGS84 * a) * e * np.sin(kepler(t)) / SPEED_OF_LIGHT**2
    np.testing.assert_allclose(SPEED_OF_LIGHT * clock, SPEED_OF_LIGHT * expected, atol=1e-3)
    assert SPEED_OF_LIGHT * np.max(np.abs(expected)) == pytest.approx(10.3, abs=0.1)


# ---------------------------------------------------------------- GRACE-B facts

@pytest.fixture(scope="module")
def grace_check():
    spec = importlib.util.spec_from_file_location(
        "check_grace_code", Path(__file__).resolve().parents[1] / "tools" / "check_grace_code.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses resolve their annotations through sys.modules
    spec.loader.exec_module(module)
    return module, module.load_case(every=6)


@needs_grace
def test_grace_iono_free_code_residuals_match_the_measured_facts(grace_check):
    """GRACE-B P1/P2 iono-free code against the POD truth + COD orbits and clocks, every 6th epoch of
    00:00-12:00, PRN 32's biased pass left out: std 0.49 m (bound 0.6), 1.14 m below 10 deg, 0.25 m above
    60 deg, per-satellite means within 0.19 m (bound 0.25)."""
    module, case = grace_check
    res = module.code_residuals(*case, np.array([0.0, 0.0, -0.5]), excluded_arcs=(module.BIASED_ARC,))
    s = module.summary(res)
    assert s["n"] > 5000
    assert s["std"] < 0.6, f"iono-free residual std {s['std']:.3f} m, bound 0.6 m"
    assert 0.9 < s["std_below_10"] < 1.4, f"below 10 deg {s['std_below_10']:.3f} m, expected about 1.14 m"
    assert s["std_above_60"] < 0.35, f"above 60 deg {s['std_above_60']:.3f} m, expected about 0.25 m"
    worst = max(abs(m) for m in s["prn_mean"].values())
    assert worst < 0.25, f"largest per-PRN mean {worst:.3f} m, bound 0.25 m"


@needs_grace
def test_grace_without_satellite_pco_leaves_block_biases(grace_check):
    """Without the IGS05 offsets the per-satellite means spread from about -1.0 m (IIA) to +0.7 m (IIR)."""
    module, (obs, truth_t, r_eci, v_eci, earth, sp3, products) = grace_check
    zero = SatelliteProducts(products.prn, 0 * products.pco_l1, 0 * products.pco_l2, 0 * products.pco_if,
                             products.p1c1_m, products.p1p2_m, products.source)
    res = module.code_residuals(obs, truth_t, r_eci, v_eci, earth, sp3, zero, np.array([0.0, 0.0, -0.5]),
                                excluded_arcs=(module.BIASED_ARC,))
    means = module.summary(res)["prn_mean"]
    assert min(means.values()) < -0.8 and max(means.values()) > 0.5
    assert means[3] < -0.5 and means[23] > 0.3  # G03 Block IIA (z 2.62 m), G23 Block IIR-B (z 0.60 m)
