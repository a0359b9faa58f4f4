"""SP3 reader and precise-orbit interpolation; broadcast against IGS final orbits and clocks (real data)."""

import logging

import numpy as np
import pytest

from fgnav.errors import FgnavInputError
from fgnav.frames import EarthOrientation
from fgnav.gnss.ephemeris import BroadcastEphemeris
from fgnav.gnss.geometry import transmit_states_eci
from fgnav.gnss.rinex import read_rinex_nav
from fgnav.gnss.sp3 import PreciseEphemeris, read_sp3

SP3 = "gnss/precise/igs15904.sp3"
BRDC = "gnss/broadcast/brdc1820.10n"
DAY_START = 1590 * 604800 + 4 * 86400  # 2010-07-01T00:00:00 GPST

log = logging.getLogger(__name__)


@pytest.fixture(scope="module")
def igs(shared_data):
    return read_sp3(shared_data / SP3)


@pytest.fixture(scope="module")
def brdc(shared_data):
    return BroadcastEphemeris(read_rinex_nav(shared_data / BRDC))


def test_sp3_header_and_first_record(igs):
    """igs15904.sp3: 96 epochs from 2010-07-01 00:00 every 15 min, 32 GPS satellites; PG02's first line."""
    assert igs.time_gps_s.size == 96 and igs.time_gps_s[0] == DAY_START
    assert np.all(np.diff(igs.time_gps_s) == 900)
    assert igs.prn.tolist() == list(range(1, 33))
    np.testing.assert_allclose(igs.pos_ecef[0, 1], [-14889160.729, -5131952.946, -21416801.336], rtol=0, atol=1e-6)
    assert igs.clock_s[0, 1] == pytest.approx(269.108429e-6, abs=1e-15)
    assert np.isnan(igs.clock_s[0, 0]), "PG01's 999999.999999 clock must read as absent"


def test_broadcast_orbit_and_clock_match_igs_final(igs, brdc):
    """brdc1820.10n against igs15904.sp3 at the 96 SP3 epochs. Records off by kilometres are detected,
    reported and left out (that day's PRN 01). Orbit 3-D RMS < 3 m; clock RMS < 10 ns after one common
    offset: broadcast polynomial without T_GD and without the periodic relativistic term, as SP3 clocks."""
    t = (igs.time_gps_s - DAY_START).astype(float)
    prn = np.repeat(igs.prn, t.size)
    tt = np.tile(t, igs.prn.size)
    index = brdc.record_index(prn, DAY_START, tt)
    p_b, _, clk_b, _ = brdc.sat_state_ecef(prn, DAY_START, tt, index=index, tgd=False, relativity=False)
    p_s, _, clk_s, _ = igs.sat_state_ecef(prn, DAY_START, tt, relativity=False)
    err = np.linalg.norm(p_b - p_s, axis=1)
    both = np.isfinite(err)
    bad_records = sorted({int(k) for k in index[both & (err > 1e3)]})
    bad_prns = sorted({int(brdc.records["prn"][k]) for k in bad_records})
    for k in bad_records:
        worst = err[both & (index == k)].max()
        log.warning("broadcast record PRN %02d Toe %d disagrees with IGS final by %.0f km", brdc.records["prn"][k],
                    brdc.records["toe_gps_s"][k], worst / 1e3)
        print(f"excluded: PRN {brdc.records['prn'][k]:02d} Toe {brdc.records['toe_gps_s'][k]} off by "
              f"{worst / 1e3:.0f} km")
    assert bad_prns == [1], f"records off by > 1 km belong to PRNs {bad_prns}, expected [1]"
    good = both & ~np.isin(index, bad_records)
    rms = np.sqrt(np.mean(err[good] ** 2))
    d_clk = clk_b - clk_s
    good_clk = good & np.isfinite(d_clk)
    offset = d_clk[good_clk].mean()
    clk_rms = np.sqrt(np.mean((d_clk[good_clk] - offset) ** 2))
    # Same comparison with the periodic relativistic term on both sides (broadcast F e sqrt(A) sin E, SP3 -2 r.v/c^2).
    _, _, clk_b_rel, _ = brdc.sat_state_ecef(prn, DAY_START, tt, index=index, tgd=False)
    _, _, clk_s_rel, _ = igs.sat_state_ecef(prn, DAY_START, tt)
    d_rel = (clk_b_rel - clk_s_rel)[good_clk]
    clk_rms_rel = np.sqrt(np.mean((d_rel - d_rel.mean()) ** 2))
    print(f"broadcast vs IGS final: orbit 3-D RMS {rms:.2f} m over {good.sum()} satellite-epochs "
          f"({np.unique(prn[good]).size} PRNs, max {err[good].max():.2f} m); clock RMS {clk_rms * 1e9:.2f} ns "
          f"(common offset {offset * 1e9:.2f} ns), with relativistic term both sides {clk_rms_rel * 1e9:.2f} ns")
    assert good.sum() > 2800
    assert rms < 3.0, f"orbit RMS {rms:.2f} m, bound 3 m"
    assert clk_rms < 10e-9, f"clock RMS {clk_rms * 1e9:.2f} ns, bound 10 ns"
    assert clk_rms_rel < 10e-9, f"clock RMS with relativity {clk_rms_rel * 1e9:.2f} ns, bound 10 ns"


def test_lagrange_interpolation_reproduces_a_smooth_orbit(brdc):
    """Tabulate the broadcast orbit every 15 min (an SP3-like table), interpolate (order 10) at the
    midpoints and compare with the orbit itself: position < 1 cm and velocity < 0.1 mm/s away from the ends."""
    prns = np.array([2, 9, 17, 28])
    t_nodes = np.arange(0.0, 86400.0, 900.0)
    # One record per PRN over the whole day (a smooth function; record changes would add small steps).
    idx = brdc.record_index(prns, DAY_START, np.full(prns.size, 43200.0))
    states = [brdc.sat_state_ecef(np.full(t_nodes.size, p), DAY_START, t_nodes, index=np.full(t_nodes.size, k))
              for p, k in zip(prns, idx, strict=True)]
    pos = np.stack([st[0] for st in states], 1)
    clk = np.stack([st[2] for st in states], 1)
    table = PreciseEphemeris({"time_gps_s": DAY_START + t_nodes.astype(np.int64), "prn": prns, "pos_ecef": pos,
                              "clock_s": clk})
    t_mid = t_nodes[5:-6] + 450.0
    q_prn = np.repeat(prns, t_mid.size)
    q_t = np.tile(t_mid, prns.size)
    q_idx = np.repeat(idx, t_mid.size)
    p_true, v_true, _, _ = brdc.sat_state_ecef(q_prn, DAY_START, q_t, index=q_idx)
    p_int, v_int, _, _ = table.sat_state_ecef(q_prn, DAY_START, q_t)
    e_pos = np.max(np.linalg.norm(p_int - p_true, axis=1))
    e_vel = np.max(np.linalg.norm(v_int - v_true, axis=1))
    print(f"order-10 Lagrange at 15-min midpoints: position {e_pos * 1e3:.3f} mm, velocity {e_vel * 1e3:.4f} mm/s")
    assert e_pos < 1e-2, f"interpolated position off by {e_pos:.2e} m, bound 1 cm"
    assert e_vel < 1e-4, f"interpolated velocity off by {e_vel:.2e} m/s, bound 0.1 mm/s"
    # At the nodes the interpolant is the table.
    p_node = table.sat_state_ecef(np.full(10, prns[0]), DAY_START, t_nodes[20:30])[0]
    np.testing.assert_allclose(p_node, pos[20:30, 0], rtol=0, atol=1e-6)
    assert np.isnan(table.sat_state_ecef([prns[0]], DAY_START, [86400.0])[0]).all(), "no extrapolation"


def test_precise_orbit_serves_the_light_time_model(igs, brdc):
    """A PreciseEphemeris is a satellite source for transmit_states_eci; broadcast and precise agree to metres."""
    earth = EarthOrientation(DAY_START, 0.0, 7200.0)
    prn = np.array([2, 5, 9, 14, 20, 27])
    t = np.full(prn.size, 3600.0)
    r_rx = np.array([6.9e6, 0.0, 0.0])
    s_p = transmit_states_eci(igs, earth, DAY_START, t, prn, r_rx)
    s_b = transmit_states_eci(brdc, earth, DAY_START, t, prn, r_rx)
    gap = np.linalg.norm(s_p.sat_pos_eci - s_b.sat_pos_eci, axis=1)
    assert gap.max() < 6.0, f"precise vs broadcast at transmit time {gap.max():.2f} m"


def test_run_log_datasets_round_trip(igs):
    back = PreciseEphemeris.from_datasets(igs.to_datasets())
    prn = np.repeat(igs.prn[1:], 3)
    t = np.tile([1000.0, 40000.0, 80000.0], igs.prn.size - 1)
    for a, b in zip(igs.sat_state_ecef(prn, DAY_START, t), back.sat_state_ecef(prn, DAY_START, t), strict=True):
        np.testing.assert_array_equal(a, b)


def test_broken_sp3_files_name_file_and_line(shared_data, tmp_path):
    lines = (shared_data / SP3).read_text().splitlines(keepends=True)
    cut = tmp_path / "cut.sp3"
    cut.write_text("".join(lines[:200]))
    with pytest.raises(FgnavInputError, match=r"cut\.sp3: line 200: truncated"):
        read_sp3(cut)
    empty = tmp_path / "empty.sp3"
    empty.write_text("")
    with pytest.raises(FgnavInputError, match=r"empty\.sp3: line 1: file is empty"):
        read_sp3(empty)
    with pytest.raises(FgnavInputError, match=r"brdc1820\.10n: line 1: not an SP3 file"):
        read_sp3(shared_data / BRDC)
