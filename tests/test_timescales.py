"""Time scales against published definitions and the IERS leap-second history."""

import os

import numpy as np
import pytest

from fgnav import timescales as ts
from fgnav.errors import FgnavInputError

PAPER_EPOCH = 1325037600  # 2022-01-01T02:00:00 GPST


def test_paper_epoch_iso_week_sow():
    # 2022-01-01 is a Saturday; GPS week 2190 began Sunday 2021-12-26 (IGS GPS-week calendar)
    assert ts.gps_seconds_from_iso("2022-01-01T02:00:00") == PAPER_EPOCH
    assert ts.iso_from_gps_seconds(PAPER_EPOCH) == "2022-01-01T02:00:00"
    week, sow = ts.gps_week_sow(PAPER_EPOCH, np.array([0.0, 6000.0]))
    assert week.tolist() == [2190, 2190]
    assert sow.tolist() == [525600.0, 531600.0]


def test_gps_week_rollovers_published_dates():
    # IS-GPS-200: week 1024 began 1999-08-22, week 2048 began 2019-04-07 (the two 10-bit rollovers)
    for iso, week in (("1999-08-22T00:00:00", 1024), ("2019-04-07T00:00:00", 2048)):
        w, sow = ts.gps_week_sow(ts.gps_seconds_from_iso(iso), np.array([0.0, -0.5]))
        assert w.tolist() == [week, week - 1], iso
        assert sow[0] == 0.0 and sow[1] == SECONDS_PER_WEEK - 0.5


SECONDS_PER_WEEK = 604800


@pytest.mark.parametrize(
    "utc_iso, gps_minus_utc",
    [
        ("1980-01-06T00:00:00", 0),  # GPS origin
        ("1999-01-01T00:00:00", 13),  # IERS Bulletin C: TAI-UTC = 32 s from 1999-01-01
        ("2004-04-06T07:51:28", 13),  # Vallado ex. 3-15: dAT = 32 s
        ("2007-04-05T12:00:00", 14),  # SOFA Earth-attitude cookbook: TAI-UTC = 33 s
        ("2012-07-01T00:00:00", 16),
        ("2015-07-01T00:00:00", 17),
        ("2017-01-01T00:00:00", 18),  # last leap second, 2016-12-31T23:59:60
        ("2022-01-01T02:00:00", 18),
    ],
)
def test_gps_minus_utc_at_known_dates(utc_iso, gps_minus_utc):
    epoch, frac = ts.gps_from_utc_iso(utc_iso)
    assert ts.leap_seconds(epoch, np.array([frac]))[0] == gps_minus_utc


def test_leap_second_boundary_2017():
    # GPS 1167264018 s is 2017-01-01T00:00:00 UTC (GPS-UTC = 18); the second before it is 23:59:60
    got = ts.leap_seconds(1167264018, np.array([-1.5, -0.5, 0.0, 0.5]))
    assert got.tolist() == [17, 17, 18, 18]


def test_leap_table_matches_iers_leap_second_file():
    # the IERS Leap_Second.dat shipped with astropy-iers-data is independent of erfa's compiled table
    import astropy_iers_data

    path = os.path.join(os.path.dirname(astropy_iers_data.__file__), "data", "Leap_Second.dat")
    rows = [ln.split() for ln in open(path) if ln.strip() and not ln.startswith("#")]
    checked = 0
    for _mjd, day, month, year, tai_utc in rows:
        if int(year) < 1981:
            continue
        iso = f"{int(year):04d}-{int(month):02d}-{int(day):02d}T00:00:00"
        epoch, _ = ts.gps_from_utc_iso(iso)
        assert ts.leap_seconds(epoch, np.array([0.0]))[0] == int(tai_utc) - 19, iso
        assert ts.leap_seconds(epoch, np.array([-1.0]))[0] == int(tai_utc) - 20, iso
        checked += 1
    assert checked >= 18


def test_tt_minus_tai_and_tt_minus_gps():
    # IAU 1991 / IERS 2010: TT - TAI = 32.184 s; TAI - GPST = 19 s
    t = np.array([0.0, 1234.5])
    tt1, tt2 = ts.gps_to_jd_tt(PAPER_EPOCH, t)
    tai1, tai2 = ts.gps_to_jd_tai(PAPER_EPOCH, t)
    gps_jd = ts.GPS_EPOCH_JD + (PAPER_EPOCH + t) / 86400.0
    np.testing.assert_allclose(((tt1 - tai1) + (tt2 - tai2)) * 86400.0, 32.184, atol=1e-9)
    np.testing.assert_allclose(((tt1 + tt2) - gps_jd) * 86400.0, 51.184, atol=1e-4)


def test_utc_julian_date_of_paper_epoch():
    # 2022-01-01T02:00:00 GPST = 01:59:42 UTC; JD of 2022-01-01T00:00 UTC is 2459580.5 (USNO)
    jd1, jd2 = ts.gps_to_jd_utc(PAPER_EPOCH, np.array([0.0]))
    assert jd1[0] == 2459580.5
    assert abs(jd2[0] * 86400.0 - (2 * 3600 - 18)) < 1e-6


def test_ut1_continuous_across_leap_second():
    # UT1-UTC jumps by +1 s when a leap second is inserted; UT1 itself must run on smoothly (step < 1 us)
    epoch = 1167264018
    t = np.array([-2.0, -1.0, 0.0, 1.0])
    ut1_1, ut1_2 = ts.gps_to_jd_ut1(epoch, t)
    step = np.diff((ut1_1 - ut1_1[0]) + ut1_2) * 86400.0
    assert np.max(np.abs(step - 1.0)) < 1e-6, step
    utc1, utc2 = ts.gps_to_jd_utc(epoch, t)
    ut1_minus_utc = ((ut1_1 - utc1) + (ut1_2 - utc2)) * 86400.0
    # IERS Bulletin A/C 52: UT1-UTC about -0.41 s before the 2017 leap second and +0.59 s after it
    assert -0.5 < ut1_minus_utc[0] < -0.3 and 0.5 < ut1_minus_utc[-1] < 0.7, ut1_minus_utc
    assert abs(ut1_minus_utc[-1] - ut1_minus_utc[0] - 1.0) < 1e-6


def test_eop_outside_table_is_an_error():
    with pytest.raises(FgnavInputError, match="EOP table"):
        ts.eop_at(ts.gps_seconds_from_iso("2035-01-01T00:00:00"), np.array([0.0]))


def test_bad_iso_is_an_error():
    with pytest.raises(FgnavInputError):
        ts.gps_seconds_from_iso("2022-13-01T00:00:00")
    with pytest.raises(FgnavInputError):
        ts.gps_seconds_from_iso("2022-01-01T00:00:00.5")


def test_eop_table_matches_vallado_example_values():
    # Vallado ex. 3-15 quotes the IERS EOP of 2004-04-06: xp -0.140682", yp 0.333309", UT1-UTC -0.4399619 s,
    # dX -0.205 mas, dY -0.136 mas; today's finals2000A revises them by up to ~0.3 mas / 20 us
    epoch, frac = ts.gps_from_utc_iso("2004-04-06T00:00:00")
    eop = ts.eop_at(epoch, np.array([frac]))
    mas = ts.ARCSEC_TO_RAD * 1e-3
    assert abs(eop.xp[0] / mas - (-140.682)) < 0.5
    assert abs(eop.yp[0] / mas - 333.309) < 0.5
    assert abs(eop.ut1_minus_tai_s[0] + 32.0 - (-0.4399619)) < 5e-5
    assert abs(eop.dx[0] / mas - (-0.205)) < 0.3 and abs(eop.dy[0] / mas - (-0.136)) < 0.3
    assert abs(eop.lod_s[0] - 0.0015563) < 3e-4  # slope of the UT1 interpolation vs the quoted LOD
