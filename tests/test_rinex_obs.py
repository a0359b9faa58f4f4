"""RINEX observation reader and writer: the GRACE-B spaceborne log, two ground files, RINEX 3, broken files.

Counts and spans are those of ../shared/data/SOURCES.md; printed values are read off the file text."""

import datetime as dt
import gzip

import hatanaka
import numpy as np
import pytest

from fgnav.errors import FgnavInputError
from fgnav.gnss.rinex_obs import read_rinex_obs, write_rinex_obs

GRACE_B = "leo/grace_b_2010-07-27/GRCB2080.10D"
GSI = "gnss/ground_obs/gsi_0759_2005-04-02/07590920.05o"
GSI_NAV = "gnss/ground_obs/gsi_0759_2005-04-02/07590920.05n"
SLAC = "gnss/ground_obs/slac_2021-04-28/slac1180.21o"
GSI_TO_RINEX3 = {"L1": "L1C", "C1": "C1C", "L2": "L2W", "P2": "C2W"}


def _gps_seconds(when: dt.datetime) -> int:
    """GPS seconds since 1980-01-06 00:00 of a GPS-time calendar epoch (GPS time has no leap seconds)."""
    return int((when - dt.datetime(1980, 1, 6)).total_seconds())


def _row(obs, seconds_since_epoch: float, system: str, prn: int) -> int:
    rows = np.flatnonzero((obs.t_tag == seconds_since_epoch) & (obs.system == ord(system)) & (obs.prn == prn))
    assert rows.size == 1, f"{rows.size} rows for {system}{prn:02d} at {seconds_since_epoch} s"
    return int(rows[0])


def assert_same_records(a, b, code_map=None, clock_resolution_s=1e-12):
    """b holds the records of a (values to 1e-3, flags, times, satellites), codes renamed by code_map; the
    receiver clock offset to the resolution of the epoch line (F15.12 in RINEX 3, F12.9 in RINEX 2)."""
    code_map = code_map or {}
    assert b.epoch_gps_s == a.epoch_gps_s
    np.testing.assert_array_equal(b.t_tag, a.t_tag)
    np.testing.assert_array_equal(b.system, a.system)
    np.testing.assert_array_equal(b.prn, a.prn)
    np.testing.assert_array_equal(b.epoch_flag, a.epoch_flag)
    np.testing.assert_allclose(b.clock_offset, a.clock_offset, rtol=0, atol=clock_resolution_s / 2 + 1e-15)
    assert set(b.values) == {code_map.get(c, c) for c in a.values}
    for code, column in a.values.items():
        np.testing.assert_allclose(b.values[code_map.get(code, code)], column, rtol=0, atol=1e-3, err_msg=code)
    for flags_a, flags_b in ((a.lli, b.lli), (a.ssi, b.ssi)):
        assert set(flags_b) == {code_map.get(c, c) for c in flags_a}
        for code, column in flags_a.items():
            np.testing.assert_array_equal(flags_b[code_map.get(code, code)], column, err_msg=code)


@pytest.fixture(scope="module")
def grace_b(shared_data):
    return read_rinex_obs(shared_data / GRACE_B)


# ------------------------------------------------------------------------------------------- real files


def test_grace_b_hatanaka_file_has_the_day_of_sources_md(grace_b):
    """SOURCES.md: 8,640 epochs 00:00:00-23:59:50, 10 s, 30 GPS PRNs; GPS time tags from the header."""
    obs = grace_b
    assert obs.version == pytest.approx(2.20)
    assert obs.epoch_gps_s == _gps_seconds(dt.datetime(2010, 7, 27))
    epochs = np.unique(obs.t_tag)
    assert epochs.size == 8640 == obs.counts["epochs"], f"{epochs.size} epochs, expected 8640"
    np.testing.assert_array_equal(np.diff(epochs), 10.0)
    assert epochs[-1] == 86390.0
    assert np.unique(obs.prn).size == 30
    assert set(np.unique(obs.system)) == {ord("G")}, "a blank system letter is GPS"
    assert obs.counts["G"] == len(obs)
    assert list(obs.values) == ["L1", "L2", "C1", "P1", "P2", "LA", "SA", "S1", "S2"]
    assert obs.header["interval"] == 10.0 and obs.header["time_system"] == "GPS"
    assert obs.header["marker"] == "GRACE B"
    # Geometric bounds of a GPS range from a 6,830-6,854 km orbit: at least the GPS perigee radius
    # (26,560 km, e < 0.03: >= 25,760 km) minus 6,854 km; at most the limb-grazing range
    # sqrt(26,560^2 - 6,378^2) + sqrt(6,854^2 - 6,378^2) = 28,300 km.
    for code in ("P1", "P2", "C1"):
        finite = obs.values[code][np.isfinite(obs.values[code])]
        assert finite.size > 0.9 * len(obs)
        assert 18.9e6 < finite.min() and finite.max() < 28.3e6, f"{code} spans {finite.min()}..{finite.max()} m"
        assert np.median(finite) > 2e7
    assert np.all(np.isnan(obs.clock_offset)), "the epoch lines carry no receiver clock offset"


def test_grace_b_values_are_the_printed_ones(grace_b):
    """First epoch, PRN 11 and PRN 32 as printed in the decompressed file (fields F14.3, LLI, SSI)."""
    obs = grace_b
    r = _row(obs, 0.0, "G", 11)
    assert obs.values["L1"][r] == pytest.approx(107576007.037, abs=1e-9)
    assert (obs.lli["L1"][r], obs.ssi["L1"][r]) == (4, 8)
    assert obs.values["L2"][r] == pytest.approx(83825474.871, abs=1e-9)
    assert obs.values["C1"][r] == pytest.approx(20471032.921, abs=1e-9)
    assert obs.values["P1"][r] == pytest.approx(20471033.589, abs=1e-9)
    assert obs.values["P2"][r] == pytest.approx(20471037.276, abs=1e-9)
    assert obs.values["LA"][r] == pytest.approx(107576003.542, abs=1e-9)
    assert (obs.values["SA"][r], obs.values["S1"][r], obs.values["S2"][r]) == (669.0, 290.0, 320.0)
    r = _row(obs, 0.0, "G", 32)
    assert obs.values["P1"][r] == pytest.approx(21828918.677, abs=1e-9)
    assert obs.values["S2"][r] == 118.0


def test_grace_b_epoch_at_six_hours_matches_its_text_columns(shared_data, grace_b):
    """The 06:00:00 epoch read from the decompressed text by fixed columns, independently of the reader."""
    lines = hatanaka.decompress((shared_data / GRACE_B).read_bytes()).decode("ascii").splitlines()
    i = lines.index(" 10 07 27 06 00 00.0000000  0  9 02 05 12 15 18 26 27 29 30")
    prns = [int(lines[i][32 + 3 * k : 35 + 3 * k]) for k in range(9)]
    assert prns == [2, 5, 12, 15, 18, 26, 27, 29, 30]
    codes = ["L1", "L2", "C1", "P1", "P2", "LA", "SA", "S1", "S2"]
    for s, prn in enumerate(prns):
        text = lines[i + 1 + 2 * s].ljust(80) + lines[i + 2 + 2 * s].ljust(80)
        r = _row(grace_b, 6 * 3600.0, "G", prn)
        for k, code in enumerate(codes):
            printed = float(text[16 * k : 16 * k + 14])
            assert grace_b.values[code][r] == printed, f"PRN {prn} {code}: {grace_b.values[code][r]} != {printed}"
            lli = text[16 * k + 14].strip()
            assert grace_b.lli[code][r] == (int(lli) if lli else 0)
    r = _row(grace_b, 6 * 3600.0, "G", 5)
    assert grace_b.values["P2"][r] == pytest.approx(21819202.830, abs=1e-9)


def test_gsi_rinex210_ground_file(shared_data):
    """GSI 0759: RINEX 2.10 GPS, 120 epochs of 30 s, 11 satellites, types L1 C1 L2 P2 (SOURCES.md);
    three file-splice comment events (flag 4) are skipped and counted."""
    obs = read_rinex_obs(shared_data / GSI)
    assert obs.version == pytest.approx(2.10)
    assert obs.epoch_gps_s == _gps_seconds(dt.datetime(2005, 4, 2))
    assert np.unique(obs.t_tag).size == 120 == obs.counts["epochs"]
    # The receiver tags drift by millisecond clock steps: 00:09:30.0010000 ... 00:59:30.0050000 in the text.
    assert obs.t_tag.max() == 59 * 60 + 30 + 0.005
    assert 570.001 in obs.t_tag and 570.0 not in obs.t_tag
    assert np.unique(obs.prn).size == 11
    assert list(obs.values) == ["L1", "C1", "L2", "P2"]
    assert obs.counts["event_records"] == 3
    np.testing.assert_array_equal(obs.header["approx_position"], [-3976219.5082, 3382372.5671, 3652512.9849])
    assert obs.header["receiver"] == "TRIMBLE 5700" and obs.header["antenna"] == "TRM29659.00"
    r = _row(obs, 0.0, "G", 3)
    assert obs.values["L1"][r] == pytest.approx(55923622.160, abs=1e-9)
    assert obs.values["C1"][r] == pytest.approx(24767686.375, abs=1e-9)
    assert obs.values["L2"][r] == pytest.approx(43647388.242, abs=1e-9) and obs.lli["L2"][r] == 4
    assert obs.values["P2"][r] == pytest.approx(24767684.822, abs=1e-9) and obs.lli["P2"][r] == 4
    assert obs.lli["L1"][r] == 0 and not obs.ssi, "this file has no signal-strength digits"
    r = _row(obs, 30.0, "G", 7)
    assert obs.values["L1"][r] == pytest.approx(-701908.445, abs=1e-9)


def test_slac_rinex211_mixed_file(shared_data):
    """SLAC: RINEX 2.11 mixed, 241 epochs, 13 GPS, 9 GLONASS, 8 Galileo satellites (SOURCES.md); 20 types
    on three header lines, 25 satellites on three epoch lines, four data lines per satellite."""
    obs = read_rinex_obs(shared_data / SLAC)
    assert np.unique(obs.t_tag).size == 241 == obs.counts["epochs"]
    sats = {s: np.unique(obs.prn[obs.system == ord(s)]).size for s in "GRE"}
    assert sats == {"G": 13, "R": 9, "E": 8}, sats
    assert set(np.unique(obs.system)) == {ord(s) for s in "GRE"}
    assert sum(obs.counts[s] for s in "GRE") == len(obs)
    assert len(obs.values) == 20 and list(obs.values)[-3:] == ["L8", "C8", "S8"]
    assert obs.header["leap_seconds"] == 18
    assert obs.epoch_gps_s == _gps_seconds(dt.datetime(2021, 4, 28, 19))
    assert np.count_nonzero(obs.t_tag == 0.0) == 25
    r = _row(obs, 0.0, "G", 15)
    assert obs.values["L1"][r] == pytest.approx(122610995.213, abs=1e-9) and obs.ssi["L1"][r] == 7
    assert obs.values["S2"][r] == pytest.approx(37.8, abs=1e-9)
    assert obs.values["C2"][r] == pytest.approx(23332082.176, abs=1e-9)
    assert np.isnan(obs.values["P1"][r]), "P1 of G15 is a blank field"
    r = _row(obs, 0.0, "G", 1)  # third satellite: values on data lines 2 and 3 after blank fields
    assert obs.values["C2"][r] == pytest.approx(23997383.805, abs=1e-9)
    assert obs.values["L5"][r] == pytest.approx(94170889.157, abs=1e-9) and obs.ssi["L5"][r] == 7
    assert obs.values["C5"][r] == pytest.approx(23997384.797, abs=1e-9)
    assert obs.values["S5"][r] == pytest.approx(42.2, abs=1e-9)
    assert np.isnan(obs.values["L6"][r])
    _row(obs, 0.0, "E", 15)  # the last satellite, on the third epoch line
    first = np.flatnonzero(obs.t_tag == 0.0)
    # The epoch line lists G15 G19 G01 ... E15 (12 GPS, 7 GLONASS, 6 Galileo); rows come by system, then PRN.
    assert "".join(chr(s) for s in obs.system[first]) == "E" * 6 + "G" * 12 + "R" * 7
    assert obs.prn[first][:6].tolist() == [7, 13, 15, 21, 27, 30]


# -------------------------------------------------------------------------------------------- RINEX 3

def _header(content: str, label: str) -> str:
    return f"{content:<60s}{label}"


RINEX3_LINES = [
    _header("     3.04           OBSERVATION DATA    M", "RINEX VERSION / TYPE"),
    _header("test", "PGM / RUN BY / DATE"),
    _header("LEO1", "MARKER NAME"),
    _header("G    5 C1C L1C S1C C2W L2W", "SYS / # / OBS TYPES"),
    _header("E    2 C1C C5Q", "SYS / # / OBS TYPES"),
    _header("     1.000", "INTERVAL"),
    _header("  2021     1     3    23    59   59.1234567     GPS", "TIME OF FIRST OBS"),
    _header("", "END OF HEADER"),
    "> 2021 01 03 23 59 59.1234567  0  3      -0.000123456789",  # line 9
    "G05" + "  21000000.123  " + " 110355000.12345" + "        45.250  " + "  21000005.500  " + "  85990000.678 7",
    "E11" + "  23000000.250  " + "  23000002.750",
    "G12" + "  22000000.500  " + " 115610000.0001",
    "> 2021 01 04 00 00 00.1234567  3  1",  # line 13
    _header("   comment inside an event record", "COMMENT"),
    "> 2021 01 04 00 00 00.1234567  1  1",
    "G05" + "  21000300.123",
    "> 2021 01 04 00 00 01.1234567  6  1",
    "G05" + " " * 16 + " 110355999.0001",
]
RINEX3_TEXT = "\n".join(RINEX3_LINES) + "\n"


def test_rinex3_text_with_flags_events_and_subsecond_tags(tmp_path):
    """A hand-written RINEX 3.04 file: per-system types, receiver clock offset, flag 1 kept, flags 3 and 6
    skipped and counted, fractional epoch second (F11.7) kept exactly across a week boundary."""
    path = tmp_path / "leo1.rnx"
    path.write_text(RINEX3_TEXT)
    obs = read_rinex_obs(path)
    assert obs.version == pytest.approx(3.04)
    # 2021-01-03 is a Sunday: GPS week 2139, 23:59:59 of day 0.
    assert obs.epoch_gps_s == 2139 * 604800 + 86399 == _gps_seconds(dt.datetime(2021, 1, 3, 23, 59, 59))
    np.testing.assert_array_equal(obs.t_tag, [0.1234567, 0.1234567, 0.1234567, 1.1234567])
    assert [chr(s) + str(p) for s, p in zip(obs.system, obs.prn, strict=True)] == ["E11", "G5", "G12", "G5"]
    np.testing.assert_array_equal(obs.epoch_flag, [0, 0, 0, 1])
    np.testing.assert_array_equal(obs.clock_offset[:3], -0.000123456789)
    assert np.isnan(obs.clock_offset[3])
    assert obs.counts == {"E": 1, "G": 3, "epochs": 2, "power_failure_epochs": 1, "event_records": 1,
                          "cycle_slip_records": 1}
    assert obs.header["obs_types"] == {"G": ("C1C", "L1C", "S1C", "C2W", "L2W"), "E": ("C1C", "C5Q")}
    assert obs.values["C1C"][0] == 23000000.25 and obs.values["C5Q"][0] == 23000002.75
    assert np.isnan(obs.values["L1C"][0]), "Galileo has no L1C type in this header"
    assert np.isnan(obs.values["C5Q"][1]), "GPS has no C5Q type"
    assert obs.values["L1C"][1] == 110355000.123 and obs.lli["L1C"][1] == 4 and obs.ssi["L1C"][1] == 5
    assert obs.values["S1C"][1] == 45.25 and obs.values["L2W"][1] == 85990000.678 and obs.ssi["L2W"][1] == 7
    assert obs.lli["L1C"][2] == 1 and np.isnan(obs.values["S1C"][2])
    assert obs.values["C1C"][3] == 21000300.123 and np.isnan(obs.values["L1C"][3])


RINEX2_LINES = [
    _header("     2.11           OBSERVATION DATA    G (GPS)", "RINEX VERSION / TYPE"),
    _header("     3    C1    P2    L1", "# / TYPES OF OBSERV"),
    _header("  2010     7    27     0     0    0.0000000     GPS", "TIME OF FIRST OBS"),
    _header("", "END OF HEADER"),
    f"{' 10  7 27  0  0  0.0000000  0  2 05G07':<68s}{-0.000012345:12.9f}",  # line 5, blank letter = GPS
    "  21000000.123    21000004.456   110355000.12345",
    "  22000000.000",
    "                            4  2",  # line 8: new types from the next epoch on
    _header("     2    C1    S1", "# / TYPES OF OBSERV"),
    _header("   types change here", "COMMENT"),
    " 10  7 27  0  0 10.0000000  6  1G05",  # cycle-slip record: one satellite, skipped
    "                                110355999.0001",
    " 10  7 27  0  0 10.0000000  1  1G05",  # line 13: power failure before this epoch, data kept
    "  21000300.500          47.250",
]


def test_rinex2_text_with_clock_offset_new_types_and_skipped_records(tmp_path):
    """A hand-written RINEX 2.11 file: receiver clock offset in columns 69-80, a flag-4 record redefining
    the observation types, a flag-6 cycle-slip record skipped, a flag-1 epoch kept."""
    path = tmp_path / "leo2.10o"
    path.write_text("\n".join(RINEX2_LINES) + "\n")
    obs = read_rinex_obs(path)
    assert obs.epoch_gps_s == _gps_seconds(dt.datetime(2010, 7, 27))
    np.testing.assert_array_equal(obs.t_tag, [0.0, 0.0, 10.0])
    assert obs.prn.tolist() == [5, 7, 5] and set(obs.system) == {ord("G")}
    np.testing.assert_array_equal(obs.clock_offset[:2], -0.000012345)
    assert np.isnan(obs.clock_offset[2])
    np.testing.assert_array_equal(obs.epoch_flag, [0, 0, 1])
    assert list(obs.values) == ["C1", "P2", "L1", "S1"]
    assert obs.values["P2"][0] == 21000004.456 and obs.values["L1"][0] == 110355000.123
    assert (obs.lli["L1"][0], obs.ssi["L1"][0]) == (4, 5)
    assert obs.values["C1"][1] == 22000000.0 and np.isnan(obs.values["P2"][1])
    assert obs.values["C1"][2] == 21000300.5 and obs.values["S1"][2] == 47.25
    assert np.isnan(obs.values["L1"][2]) and np.isnan(obs.values["S1"][0])
    assert obs.counts["event_records"] == 1 and obs.counts["cycle_slip_records"] == 1
    assert obs.counts["power_failure_epochs"] == 1 and obs.counts["epochs"] == 2


def test_rinex2_ground_file_round_trips_through_rinex3(shared_data, tmp_path):
    obs = read_rinex_obs(shared_data / GSI)
    path = write_rinex_obs(tmp_path / "gsi.rnx", obs, version=3.04, code_map=GSI_TO_RINEX3)
    again = read_rinex_obs(path)
    assert again.version == pytest.approx(3.04)
    assert again.header["obs_types"] == {"G": ("L1C", "C1C", "L2W", "C2W")}
    assert_same_records(obs, again, GSI_TO_RINEX3)


def test_mixed_file_round_trips_through_rinex3_and_back_to_rinex2(shared_data, tmp_path):
    obs = read_rinex_obs(shared_data / SLAC)
    to3 = {c: c + "X" for c in obs.values}
    v3 = read_rinex_obs(write_rinex_obs(tmp_path / "slac.rnx", obs, version=3.04, code_map=to3))
    assert_same_records(obs, v3, to3)
    assert set(v3.header["obs_types"]) == {"G", "R", "E"}
    v2 = read_rinex_obs(write_rinex_obs(tmp_path / "slac.21o", v3, version=2.11,
                                        code_map={v: k for k, v in to3.items()}))
    assert_same_records(obs, v2)
    assert v2.header["leap_seconds"] == 18


def test_rinex3_clock_offsets_and_flags_survive_writing(tmp_path):
    path = tmp_path / "leo1.rnx"
    path.write_text(RINEX3_TEXT)
    obs = read_rinex_obs(path)
    assert_same_records(obs, read_rinex_obs(write_rinex_obs(tmp_path / "again.rnx", obs, version=3.04)))
    to2 = {"C1C": "C1", "L1C": "L1", "S1C": "S1", "C2W": "P2", "L2W": "L2", "C5Q": "C5"}
    assert_same_records(obs, read_rinex_obs(write_rinex_obs(tmp_path / "v2.21o", obs, version=2.11,
                                                            code_map=to2)), to2, clock_resolution_s=1e-9)


def test_writer_refuses_codes_of_the_wrong_length(shared_data, tmp_path):
    obs = read_rinex_obs(shared_data / GSI)
    with pytest.raises(ValueError, match="3-character"):
        write_rinex_obs(tmp_path / "x.rnx", obs, version=3.04)


# ------------------------------------------------------------------------------------------ compression


def test_hatanaka_gzip_and_unix_compress_give_the_plain_read(shared_data, tmp_path):
    """The GRACE-B Compact RINEX file equals its CRX2RNX-expanded text; a written file compressed with
    rnx2crx (hatanaka.compress), gzip and Unix compress reads back equal to the plain file."""
    plain_text = tmp_path / "grcb2080.10o"
    plain_text.write_bytes(hatanaka.decompress((shared_data / GRACE_B).read_bytes()))
    gsi = read_rinex_obs(shared_data / GSI)
    written = write_rinex_obs(tmp_path / "gsi.05o", gsi, version=2.11)
    plain = read_rinex_obs(written)
    assert_same_records(gsi, plain)
    rnx = written.read_bytes()
    variants = {
        "gsi.05d": hatanaka.compress(rnx, compression="none"),
        "gsi.05d.gz": hatanaka.compress(rnx, compression="gz"),
        "gsi.05o.gz": gzip.compress(rnx),
        "gsi.05d.Z": hatanaka.compress(rnx, compression="Z"),
        "no_extension": hatanaka.compress(rnx, compression="none"),
    }
    assert variants["gsi.05d"][60:71] == b"CRINEX VERS"
    for name, content in variants.items():
        (tmp_path / name).write_bytes(content)
        assert_same_records(plain, read_rinex_obs(tmp_path / name))
    v3 = write_rinex_obs(tmp_path / "gsi.rnx", gsi, version=3.04, code_map=GSI_TO_RINEX3)
    (tmp_path / "gsi.crx").write_bytes(hatanaka.compress(v3.read_bytes(), compression="none"))
    assert_same_records(read_rinex_obs(v3), read_rinex_obs(tmp_path / "gsi.crx"))


def test_grace_b_compact_file_equals_its_expanded_text(shared_data, grace_b, tmp_path):
    plain_text = tmp_path / "grcb2080.10o"
    plain_text.write_bytes(hatanaka.decompress((shared_data / GRACE_B).read_bytes()))
    assert_same_records(grace_b, read_rinex_obs(plain_text))


# ------------------------------------------------------------------------------------------- bad files


def _refused(path, *fragments):
    with pytest.raises(FgnavInputError) as info:
        read_rinex_obs(path)
    message = str(info.value)
    assert "\n" not in message
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    return message


def test_bad_files_are_refused_naming_file_and_line(shared_data, tmp_path):
    lines = (shared_data / GSI).read_text().splitlines(keepends=True)
    truncated = tmp_path / "truncated.05o"
    truncated.write_text("".join(lines[:200]))
    _refused(truncated, "line 198", "truncated file")
    _refused(shared_data / GSI_NAV, "line 1", "not an observation file")
    blank = tmp_path / "blank.05o"
    blank.write_text("\n\n")
    _refused(blank, "line 1", "empty")
    garbage = tmp_path / "garbage.05o"
    garbage.write_text("".join(lines[:26]) + " this is not an epoch line\n" + "".join(lines[27:]))
    _refused(garbage, "line 27", "epoch line does not parse")
    headless = tmp_path / "headless.05o"
    headless.write_text("".join(ln for ln in lines[:20] if "END OF HEADER" not in ln))
    _refused(headless, "no 'END OF HEADER'")
    no_version = tmp_path / "no_version.05o"
    no_version.write_text("".join(lines[1:]))
    _refused(no_version, "line 1", "RINEX VERSION / TYPE")
    bad_value = tmp_path / "bad_value.05o"
    bad_value.write_text("".join(lines[:19]) + lines[19][:20] + "2476x686.375" + lines[19][32:] + "".join(lines[20:]))
    _refused(bad_value, "line 20, column 17", "C1", "2476x686.3")
    corrupt = tmp_path / "corrupt.05d"
    corrupt.write_bytes(hatanaka.compress((shared_data / GSI).read_bytes(), compression="none")[:3000])
    with pytest.raises(FgnavInputError, match="corrupt.05d"):
        read_rinex_obs(corrupt)


def test_rinex3_satellite_count_mismatch_and_glonass_time_refused(tmp_path):
    text = RINEX3_TEXT.replace("0  3      -0.000123456789", "0  4      -0.000123456789")
    short = tmp_path / "short.rnx"
    short.write_text(text)
    _refused(short, "line 13", "announces 4 satellites")
    long = tmp_path / "long.rnx"
    long.write_text(RINEX3_TEXT.replace("0  3      -0.000123456789", "0  2      -0.000123456789"))
    _refused(long, "line 12", "expected an epoch line")
    glonass = tmp_path / "glo.rnx"
    glonass.write_text(RINEX3_TEXT.replace("59.1234567     GPS", "59.1234567     GLO"))
    _refused(glonass, "'GLO'")
    bad_epoch = tmp_path / "bad_epoch.rnx"
    bad_epoch.write_text(RINEX3_TEXT.replace("> 2021 01 03 23 59 59.1234567", "> 2021 13 03 23 59 59.1234567"))
    _refused(bad_epoch, "line 9", "epoch line does not parse")
