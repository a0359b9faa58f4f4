"""RINEX navigation reader: real IGS/station files, format variants and broken files."""

import gzip
import logging
import time

import numpy as np
import pytest

from fgnav.errors import FgnavInputError
from fgnav.gnss.rinex import read_rinex_nav

BRDC_2010 = "gnss/broadcast/brdc1820.10n"
BRDC_2022 = "gnss/broadcast/brdc0010.22n"
ELKO = "gnss/broadcast/ELKO00USA_R_20182100000_01D_MN.rnx.gz"


def _lines(shared_data, name):
    return (shared_data / name).read_text().splitlines(keepends=True)


def test_rinex2_daily_file_matches_its_printed_values(shared_data):
    """Counts from SOURCES.md (421 records, 32 PRNs) and values read off the file text (header and PRN 1)."""
    nav = read_rinex_nav(shared_data / BRDC_2010)
    assert nav.n_records == 421, f"{nav.n_records} records, expected 421"
    assert np.unique(nav.records["prn"]).size == 32
    assert nav.leap_seconds == 15
    np.testing.assert_allclose(nav.iono_alpha, [0.4657e-08, 0.1490e-07, -0.5960e-07, -0.1192e-06], rtol=0)
    np.testing.assert_allclose(nav.iono_beta, [0.8192e05, 0.8192e05, -0.6554e05, -0.5243e06], rtol=0)
    r = {k: v[0] for k, v in nav.records.items()}
    assert r["prn"] == 1
    assert r["af0"] == -0.136290676892e-03 and r["af1"] == -0.397903932026e-11
    assert r["sqrt_a"] == 0.515480139732e04 and r["e"] == 0.483528291807e-02
    assert r["toe_sow"] == 345600.0 and r["week"] == 1590.0
    assert r["sv_health"] == 63.0, "PRN 1's first record is flagged unhealthy in the file"
    # 2010-07-01 00:00:00 GPST = week 1590, day 4 -> 1590*604800 + 4*86400
    assert r["toc_gps_s"] == 1590 * 604800 + 4 * 86400 == r["toe_gps_s"]


def test_rinex3_mixed_file_keeps_gps_and_counts_other_systems(shared_data):
    """ELKO 3.03 mixed file: 225 GPS records of 32 PRNs; GLONASS 494, Galileo 1293, BeiDou 106 (SOURCES.md)."""
    nav = read_rinex_nav(shared_data / ELKO)
    assert nav.version == pytest.approx(3.03)
    assert nav.n_records == 225 and np.unique(nav.records["prn"]).size == 32
    assert nav.skipped == {"R": 494, "E": 1293, "C": 106}, nav.skipped
    assert nav.leap_seconds == 18
    np.testing.assert_allclose(nav.iono_alpha, [4.6566e-09, 1.4901e-08, -5.9605e-08, -5.9605e-08], rtol=0)
    # G02 2018-07-29 00:00:00 (Sunday): Toe = 0 s of week 2012, first record after the week rollover.
    k = np.flatnonzero((nav.records["prn"] == 2) & (nav.records["toe_sow"] == 0.0))[0]
    assert nav.records["week"][k] == 2012
    assert nav.records["toe_gps_s"][k] == 2012 * 604800 == nav.records["toc_gps_s"][k]
    assert nav.records["transmission_time"][k] == -7182.0


def test_rinex2_2022_file_and_gzip_give_identical_records(shared_data, tmp_path):
    plain = read_rinex_nav(shared_data / BRDC_2022)
    packed = tmp_path / "brdc0010.22n.gz"
    packed.write_bytes(gzip.compress((shared_data / BRDC_2022).read_bytes()))
    zipped = read_rinex_nav(packed)
    assert plain.n_records == 422 and plain.leap_seconds == 18
    for name, values in plain.records.items():
        np.testing.assert_array_equal(values, zipped.records[name], err_msg=name)


def test_daily_file_parses_fast(shared_data):
    start = time.perf_counter()
    read_rinex_nav(shared_data / BRDC_2010)
    elapsed = time.perf_counter() - start
    print(f"brdc1820.10n parsed in {elapsed * 1e3:.1f} ms")
    assert elapsed < 0.5, f"daily file took {elapsed:.3f} s to parse, bound 0.5 s"


def test_lowercase_d_exponents_and_blank_fields(shared_data, tmp_path):
    lines = _lines(shared_data, BRDC_2010)
    header, rec = lines[:8], lines[8:16]
    rec = [ln.replace("D", "d") for ln in rec]
    rec[7] = rec[7][:22] + " " * 19 + "\n"  # blank fit interval
    path = tmp_path / "small.10n"
    path.write_text("".join(header + rec))
    nav = read_rinex_nav(path)
    assert nav.n_records == 1
    assert nav.records["af0"][0] == -0.136290676892e-03
    assert nav.records["fit_interval"][0] == 4.0, "a blank fit interval means the 4-hour default"


def test_bad_record_is_logged_with_its_line_and_skipped(shared_data, tmp_path, caplog):
    lines = _lines(shared_data, BRDC_2010)
    broken = lines[:40]
    broken[18] = broken[18][:10] + "0.51x48013D+04" + broken[18][24:]  # inside record 2 (file line 19)
    path = tmp_path / "bad.10n"
    path.write_text("".join(broken))
    with caplog.at_level(logging.WARNING, logger="fgnav.gnss.rinex"):
        nav = read_rinex_nav(path)
    assert nav.n_records == 3, f"{nav.n_records} records kept, expected 3 of 4"
    assert nav.skipped.get("bad") == 1
    assert "line 17" in caplog.text and "bad.10n" in caplog.text, caplog.text


def test_truncated_file_names_file_and_line(shared_data, tmp_path):
    lines = _lines(shared_data, BRDC_2010)
    path = tmp_path / "cut.10n"
    path.write_text("".join(lines[:8 + 8 * 3 + 5]))
    with pytest.raises(FgnavInputError, match=r"cut\.10n: line 37: truncated"):
        read_rinex_nav(path)


def test_truncated_header_names_file_and_line(shared_data, tmp_path):
    path = tmp_path / "head.10n"
    path.write_text("".join(_lines(shared_data, BRDC_2010)[:5]))
    with pytest.raises(FgnavInputError, match=r"head\.10n: line 5: truncated header"):
        read_rinex_nav(path)


def test_empty_file_names_file_and_line(tmp_path):
    path = tmp_path / "empty.10n"
    path.write_text("")
    with pytest.raises(FgnavInputError, match=r"empty\.10n: line 1: file is empty"):
        read_rinex_nav(path)


def test_non_rinex_file_names_file_and_line(shared_data, tmp_path):
    with pytest.raises(FgnavInputError, match=r"igs15904\.sp3: line 1: not a RINEX file"):
        read_rinex_nav(shared_data / "gnss/precise/igs15904.sp3")
    path = tmp_path / "obs.05o"
    path.write_text("     2.10           OBSERVATION DATA    G (GPS)             RINEX VERSION / TYPE\n")
    with pytest.raises(FgnavInputError, match=r"obs\.05o: line 1: field file type"):
        read_rinex_nav(path)


def test_rinex4_lnav_records_read_and_others_skipped(shared_data, tmp_path):
    """A RINEX 4 file built from ELKO's first GPS and Galileo records (v4 adds '> EPH' headers)."""
    text = gzip.decompress((shared_data / ELKO).read_bytes()).decode().splitlines(keepends=True)
    end = next(i for i, ln in enumerate(text) if "END OF HEADER" in ln)
    gps = text[end + 1 : end + 9]
    gal_start = next(i for i, ln in enumerate(text) if ln.startswith("E"))
    gal = text[gal_start : gal_start + 8]
    body = ["     4.00           N: GNSS NAV DATA    M: MIXED            RINEX VERSION / TYPE\n",
            "    18                                                      LEAP SECONDS        \n",
            "                                                            END OF HEADER       \n",
            "> EPH G02 LNAV\n", *gps, "> EPH E02 INAV\n", *gal,
            "> STO G02 LNAV\n", "    2018 07 28 22 00 00 GPUT\n", "     5.976000000000E+05 0.0 0.0 0.0\n",
            "> EPH G02 CNAV\n", *gps, "    0.0\n"]
    path = tmp_path / "v4.rnx"
    path.write_text("".join(body))
    nav4 = read_rinex_nav(path)
    nav3 = read_rinex_nav(shared_data / ELKO)
    assert nav4.n_records == 1
    assert nav4.skipped == {"E": 1, "STO": 1, "G CNAV": 1}, nav4.skipped
    for name, values in nav4.records.items():
        assert values[0] == nav3.records[name][0], name
