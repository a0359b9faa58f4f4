"""Simulated carrier phase (L1, L2 in /obs) against truth recomputed here, and the /truth tables of its arcs,
ambiguities, slips and wind-up.

The geometry is recomputed independently of the simulator (light time by fixed-point iteration on the
broadcast ephemeris in ITRF rotated to J2000 at transmit time, the T_GD-free satellite clock, the antenna
offset turned by the truth attitude, the Earth's Shapiro delay). Three runs of one seed differ in one setting
each, so their phase differences isolate one term: the cycle slips (slip rate zero) and the wind-up
(``phase_windup = false``); nothing else may change between them.
"""

from pathlib import Path

import numpy as np
import pytest

from fgnav.attitude import quat_to_rotmat
from fgnav.config import load_scenario
from fgnav.constants import SPEED_OF_LIGHT
from fgnav.ephemerides import sun_position_j2000
from fgnav.frames import EarthOrientation
from fgnav.gnss.corrections import F_L1, F_L2, LAMBDA_L1, LAMBDA_L2, iono_free_coefficients, shapiro_delay
from fgnav.gnss.ephemeris import BroadcastEphemeris
from fgnav.gnss.rinex_obs import RinexObs, read_rinex_obs, write_rinex_obs
from fgnav.gnss.satellite_attitude import gps_nominal_attitude
from fgnav.gnss.windup import IONO_FREE_WINDUP_M_PER_CYCLE, ZENITH_ANTENNA_AXES_B, windup_fraction
from fgnav.runlog import read_runlog, write_runlog
from fgnav.sim import build_runlog

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "leo_gps_only.toml"
A1, A2 = iono_free_coefficients()
GAMMA = (F_L1 / F_L2) ** 2
PHASE_SIGMA_ZENITH = 0.002
CODE_SIGMA_ZENITH = 0.1
FLOOR = np.radians(5.0)
SLIP_RATE_PER_H = 40.0
LLI_FRACTION = 0.3


def _scenario(tmp: Path, name: str, **changes: str) -> Path:
    """The 2 h GPS-only scenario cut to 1800 s with GPS time tags (the epochs fall on the truth samples)."""
    text = SCENARIO.read_text()
    edits = {"duration_s = 7200.0": "duration_s = 1800.0", 'time_tags = "receiver"': 'time_tags = "gps"',
             "cycle_slip_rate_per_sat_h = 0.5": f"cycle_slip_rate_per_sat_h = {SLIP_RATE_PER_H}",
             "cycle_slip_lli_fraction = 0.5": f"cycle_slip_lli_fraction = {LLI_FRACTION}", **changes}
    for old, new in edits.items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp / f"{name}.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Run logs (read back from their files) of the base run and its two one-setting variants."""
    tmp = tmp_path_factory.mktemp("phase")
    variants = {"base": {}, "no_slips": {f"cycle_slip_rate_per_sat_h = {SLIP_RATE_PER_H}":
                                         "cycle_slip_rate_per_sat_h = 0.0"},
                "no_windup": {"phase_windup = true": "phase_windup = false"}}
    out = {}
    for name, change in variants.items():
        sc = load_scenario(_scenario(tmp, name, **change))
        log, _ = build_runlog(sc)
        out[name] = read_runlog(write_runlog(tmp / f"{name}.h5", log))
    return out


def _geometry(log):
    """Per /obs row: range + receiver clock - c dt_sv + Shapiro (m), elevation (rad), satellite position at
    transmit time and antenna position (J2000, m), transmit times (s)."""
    obs, truth = log.obs, log.truth
    k = np.rint(np.interp(obs.t, truth.t, np.arange(truth.t.size))).astype(int)
    assert np.allclose(truth.t[k], obs.t, atol=1e-9), "GPS time tags fall on the truth samples"
    rot = quat_to_rotmat(truth.q_ib[k])
    r_ant = truth.r_eci[k] + rot @ obs.spec.antenna_offset_b
    eph = BroadcastEphemeris.from_datasets(log.ephemeris)
    earth = EarthOrientation(log.epoch_gps_s, -1.0, float(obs.t.max()) + 1.0)
    tau = np.full(obs.t.size, 0.07)
    for _ in range(6):
        pos, vel, clk, _ = eph.sat_state_ecef(obs.prn, log.epoch_gps_s, obs.t - tau, tgd=False)
        r_sat, _ = earth.itrf_to_j2000(obs.t - tau, pos, vel)
        tau = np.linalg.norm(r_sat - r_ant, axis=1) / SPEED_OF_LIGHT
    up = r_ant / np.linalg.norm(r_ant, axis=1, keepdims=True)
    los = (r_sat - r_ant) / np.linalg.norm(r_sat - r_ant, axis=1, keepdims=True)
    elevation = np.arcsin(np.einsum("ni,ni->n", los, up))
    model = (np.linalg.norm(r_sat - r_ant, axis=1) + truth.clock_bias[k] - SPEED_OF_LIGHT * clk
             + shapiro_delay(r_sat, r_ant))
    return model, elevation, r_sat, r_ant, rot, obs.t - tau


def _sigma(zenith, elevation):
    return zenith / np.sin(np.maximum(elevation, FLOOR))


def _runs_of(log):
    """Arc id per row recomputed from the rows themselves: a PRN's consecutive 10 s epochs."""
    obs = log.obs
    epoch = np.rint(obs.t_tag / obs.spec.interval_s).astype(int)
    order = np.lexsort((epoch, obs.prn))
    new = np.r_[True, (np.diff(obs.prn[order]) != 0) | (np.diff(epoch[order]) != 1)]
    arc = np.empty(obs.t.size, int)
    arc[order] = np.cumsum(new) - 1
    first_of_sat = np.zeros(obs.t.size, bool)
    first_of_sat[order] = np.r_[True, np.diff(obs.prn[order]) != 0]
    first = np.zeros(obs.t.size, bool)
    first[order] = new
    return arc, first, first_of_sat


def _slip_sums(log, arc):
    """Per row, the sums of the /truth slips (dn1, dn2) on its arc up to and including its epoch."""
    slips = log.truth.extra["phase_slips"]
    obs = log.obs
    row_of = {(round(float(t), 6), int(k)): i for i, (t, k) in enumerate(zip(obs.t, obs.prn, strict=True))}
    rows = np.array([row_of[(round(float(t), 6), int(k))] for t, k in zip(slips["t"], slips["prn"], strict=True)],
                    dtype=int)
    s1, s2 = np.zeros(obs.t.size), np.zeros(obs.t.size)
    for r, d1, d2 in zip(rows, slips["dn1"], slips["dn2"], strict=True):
        later = (arc == arc[r]) & (obs.t >= obs.t[r])
        s1[later] += d1
        s2[later] += d2
    return s1, s2, rows


def _arc_ambiguities(log, arc):
    """Per row, the (n1, n2) of /truth/phase_arcs matched by PRN and start time to the recomputed arcs."""
    table = log.truth.extra["phase_arcs"]
    obs = log.obs
    start = {(int(k), round(float(t), 6)): i for i, (k, t) in enumerate(zip(table["prn"], table["t_start"],
                                                                           strict=True))}
    n = arc.max() + 1
    n1, n2 = np.full(n, np.nan), np.full(n, np.nan)
    for a in range(n):
        rows = np.flatnonzero(arc == a)
        i = start[(int(obs.prn[rows[0]]), round(float(obs.t[rows[0]]), 6))]
        assert abs(table["t_end"][i] - obs.t[rows[-1]]) < 1e-6
        n1[a], n2[a] = table["n1_cycles"][i], table["n2_cycles"][i]
    return n1[arc], n2[arc]


def _check_white(name, z, groups):
    """Normalised residuals: mean 0, std 1 overall and per group of >= 30 rows, within 4.5 sigma."""
    n = z.size
    assert abs(z.mean()) < 4.5 / np.sqrt(n), f"{name}: mean {z.mean():.4f} over {n} rows"
    assert abs(z.std() - 1.0) < 4.5 / np.sqrt(2 * n), f"{name}: std {z.std():.4f} of 1"
    for g in np.unique(groups):
        zg = z[groups == g]
        if zg.size >= 30:
            assert abs(zg.mean()) < 4.5 / np.sqrt(zg.size), f"{name} arc {g}: mean {zg.mean():.3f} over {zg.size}"


def test_arcs_and_loss_of_lock_flags_follow_the_tracking(runs):
    log = runs["base"]
    obs = log.obs
    arc, first, first_of_sat = _runs_of(log)
    table = log.truth.extra["phase_arcs"]
    assert table["prn"].size == arc.max() + 1 > np.unique(obs.prn).size, "re-acquisitions make more arcs"
    assert np.array_equal(log.truth.extra["phase_arc"] >= 0, np.ones(obs.t.size, bool))
    _, _, slip_rows = _slip_sums(log, arc)
    flagged = slip_rows[log.truth.extra["phase_slips"]["lli_flagged"] == 1]
    expected = (first & ~first_of_sat)
    expected[flagged] = True
    for code in ("L1", "L2"):
        assert np.array_equal((obs.lli[code] & 1) == 1, expected), code
    assert not np.any(first[slip_rows]), "no slip on an arc's first epoch"
    fractions = [table[c] % 1.0 for c in ("n1_cycles", "n2_cycles")]
    assert all(0.05 < np.std(f) and np.ptp(f) > 0.5 for f in fractions), "ambiguities carry a fraction"
    assert np.all(np.abs(table["n1_cycles"]) <= 1e6 + 1) and np.std(table["n1_cycles"]) > 1e5


def test_iono_free_phase_is_geometry_plus_windup_plus_arc_ambiguity_and_slips(runs):
    log = runs["base"]
    obs = log.obs
    model, elevation, *_ = _geometry(log)
    arc, _, _ = _runs_of(log)
    n1, n2 = _arc_ambiguities(log, arc)
    s1, s2, _ = _slip_sums(log, arc)
    phase_if = A1 * LAMBDA_L1 * obs.values["L1"] + A2 * LAMBDA_L2 * obs.values["L2"]
    windup = log.truth.extra["phase_windup_cycles"]
    resid = (phase_if - model - IONO_FREE_WINDUP_M_PER_CYCLE * windup
             - (A1 * LAMBDA_L1 * (n1 + s1) + A2 * LAMBDA_L2 * (n2 + s2)))
    sigma_if = np.hypot(A1, A2) * _sigma(PHASE_SIGMA_ZENITH, elevation)
    _check_white("iono-free phase", resid / sigma_if, arc)
    assert np.percentile(np.abs(resid), 99) < 0.05, "centimetres at most, below 5 deg elevation included"
    # without the slips of the truth table the residual steps by whole iono-free slip sizes
    assert np.max(np.abs(resid + A1 * LAMBDA_L1 * s1 + A2 * LAMBDA_L2 * s2)) > 1.0


def test_geometry_free_phase_plus_code_cancels_the_ionosphere(runs):
    log = runs["base"]
    obs = log.obs
    _, elevation, *_ = _geometry(log)
    arc, _, _ = _runs_of(log)
    n1, n2 = _arc_ambiguities(log, arc)
    s1, s2, _ = _slip_sums(log, arc)
    windup = log.truth.extra["phase_windup_cycles"]
    gf = (LAMBDA_L1 * obs.values["L1"] - LAMBDA_L2 * obs.values["L2"]) + (obs.values["P1"] - obs.values["P2"])
    resid = gf - LAMBDA_L1 * (n1 + s1) + LAMBDA_L2 * (n2 + s2) - (LAMBDA_L1 - LAMBDA_L2) * windup
    sigma = np.sqrt(2.0 * _sigma(CODE_SIGMA_ZENITH, elevation) ** 2 + 2.0 * _sigma(PHASE_SIGMA_ZENITH, elevation) ** 2)
    # what remains per satellite is the constant P1 - P2 code bias (1 - gamma) c T_GD of the products
    products = log.products
    bias = dict(zip(products["prn"].tolist(), products["p1p2_m"].tolist(), strict=True))
    resid -= np.array([bias[int(k)] for k in obs.prn])
    _check_white("geometry-free phase + code", resid / sigma, arc)
    # the phase is advanced: lambda1 L1 - lambda2 L2 = +(gamma - 1) I1 (decimetres) where the code has -(gamma - 1) I1
    phase_gf = LAMBDA_L1 * (obs.values["L1"] - n1 - s1) - LAMBDA_L2 * (obs.values["L2"] - n2 - s2)
    assert np.percentile(phase_gf, 1) > 0.05 and np.median(phase_gf) < 5.0 * (GAMMA - 1.0)


def test_cycle_slips_are_where_the_truth_says_with_their_sizes_and_flags(runs):
    base, clean = runs["base"], runs["no_slips"]
    assert np.array_equal(base.obs.t, clean.obs.t) and np.array_equal(base.obs.prn, clean.obs.prn)
    for code in ("C1", "P1", "P2", "D1", "S1"):
        assert np.array_equal(base.obs.values[code], clean.obs.values[code]), f"{code} moved with the slips"
    arc, first, _ = _runs_of(base)
    s1, s2, rows = _slip_sums(base, arc)
    for code, s in (("L1", s1), ("L2", s2)):
        step = base.obs.values[code] - clean.obs.values[code]
        assert np.max(np.abs(step - s)) < 1e-6, code
    slips = base.truth.extra["phase_slips"]
    assert clean.truth.extra["phase_slips"]["t"].size == 0 and np.all(clean.obs.lli["L1"][~first] == 0)
    # statistics: a Poisson count per satellite-hour of non-first epochs, a binomial LLI fraction
    n = slips["t"].size
    expected = SLIP_RATE_PER_H / 3600.0 * base.obs.spec.interval_s * np.count_nonzero(~first)
    assert abs(n - expected) < 4.5 * np.sqrt(expected), f"{n} slips, {expected:.1f} expected"
    frac = slips["lli_flagged"].mean()
    assert abs(frac - LLI_FRACTION) < 4.5 * np.sqrt(LLI_FRACTION * (1 - LLI_FRACTION) / n), f"LLI fraction {frac:.2f}"
    dn1, dn2 = slips["dn1"], slips["dn2"]
    assert np.all((dn1 != 0) | (dn2 != 0))
    kinds = {"equal small": (dn1 == dn2) & (np.abs(dn1) <= 2),
             "unequal small": (dn1 != dn2) & (np.abs(dn1) <= 2) & (np.abs(dn1 - dn2) == 1),
             "9:7": (np.abs(dn1) == 9) & (dn1 * 7 == dn2 * 9),
             "large": (np.abs(dn1) >= 3) & (np.abs(dn2) >= 3) & ~((np.abs(dn1) == 9) & (dn1 * 7 == dn2 * 9))}
    for name, mask in kinds.items():
        assert mask.sum() >= 3, f"{name}: {mask.sum()} of {n}"
    assert sum(m.sum() for m in kinds.values()) == n
    # the 9:7 kind hides in the geometry-free phase (3.2 mm) and shows in the widelane (2 cycles)
    gf_97 = 9 * LAMBDA_L1 - 7 * LAMBDA_L2
    assert abs(gf_97) < 0.004


def test_windup_is_the_yaw_steering_term_and_the_flag_removes_exactly_it(runs):
    base, off = runs["base"], runs["no_windup"]
    _, _, r_sat, r_ant, rot, t_tx = _geometry(base)
    arc, _, _ = _runs_of(base)
    k = (r_ant - r_sat) / np.linalg.norm(r_ant - r_sat, axis=1, keepdims=True)
    fraction = windup_fraction(k, gps_nominal_attitude(r_sat, sun_position_j2000(base.epoch_gps_s, t_tx)),
                               rot @ ZENITH_ANTENNA_AXES_B)
    recomputed = np.empty_like(fraction)
    for a in np.unique(arc):
        rows = np.flatnonzero(arc == a)
        rows = rows[np.argsort(base.obs.t[rows])]
        recomputed[rows] = np.unwrap(fraction[rows], period=1.0)
    windup = base.truth.extra["phase_windup_cycles"]
    assert np.max(np.abs(windup - recomputed)) < 1e-6
    for code in ("L1", "L2"):
        assert np.max(np.abs(base.obs.values[code] - off.obs.values[code] - windup)) < 1e-6, code
    assert np.all(off.truth.extra["phase_windup_cycles"] == 0.0)
    change = np.array([np.ptp(windup[arc == a]) for a in np.unique(arc) if np.sum(arc == a) >= 60])
    assert change.size >= 5
    assert 0.02 < np.median(change) < 0.3 and change.max() < 0.5, np.round(change, 3)


def test_phase_and_its_flags_round_trip_through_rinex(runs, tmp_path):
    obs = runs["base"].obs
    codes = ("C1", "P1", "P2", "L1", "L2", "D1", "D2", "S1", "S2")
    rinex = RinexObs(version=2.11, epoch_gps_s=runs["base"].epoch_gps_s, t_tag=obs.t_tag, system=obs.system,
                     prn=obs.prn.astype(np.int16), values={c: obs.values[c] for c in codes}, lli=dict(obs.lli),
                     ssi=dict(obs.ssi), epoch_flag=np.zeros(obs.t.size, np.int8),
                     clock_offset=np.full(obs.t.size, np.nan),
                     header={"obs_types": {"G": codes}, "interval": obs.spec.interval_s}, counts={})
    back = read_rinex_obs(write_rinex_obs(tmp_path / "sim.10o", rinex, version=2.11))
    assert np.allclose(back.t_tag + back.epoch_gps_s - rinex.epoch_gps_s, obs.t_tag, atol=1e-6)
    for code in ("L1", "L2"):
        assert np.max(np.abs(back.values[code] - obs.values[code])) <= 5e-4 + 1e-6
        assert np.array_equal(back.lli[code], obs.lli[code]), code


def test_one_missing_epoch_starts_a_new_arc_flagged_on_re_acquisition():
    from fgnav.gnss.observables import tracking_arcs

    # PRN 5 at epochs 0-3, missing 4, back 5-6; PRN 9 at 2-6 throughout; rows sorted by epoch then PRN
    epoch = np.array([0, 1, 2, 2, 3, 3, 4, 5, 5, 6, 6])
    prn = np.array([5, 5, 5, 9, 5, 9, 9, 5, 9, 5, 9])
    arcs = tracking_arcs(epoch, prn)
    assert arcs.count == 3
    assert np.array_equal(arcs.arc, [0, 0, 0, 2, 0, 2, 2, 1, 2, 1, 2])
    assert np.array_equal(arcs.restart, [False] * 7 + [True] + [False] * 3)
    assert np.array_equal(np.flatnonzero(arcs.first), [0, 3, 7])


def test_phase_keys_are_read_in_si_and_bounded(tmp_path):
    from fgnav.errors import FgnavInputError
    from fgnav.gnss.observables import ObservationSpec

    spec = ObservationSpec.from_section(load_scenario(SCENARIO).observations.values)
    assert spec.cycle_slip_rate == pytest.approx(0.5 / 3600.0) and spec.cycle_slip_lli_fraction == 0.5
    assert spec.l1_sigma_zenith == spec.l2_sigma_zenith == 0.002 and spec.phase_windup
    assert "L1" in spec.signals and "L2" in spec.signals
    assert ObservationSpec().cycle_slip_rate == 0.0, "slips are off unless a scenario asks for them"
    with pytest.raises(FgnavInputError, match=r"cycle_slip_lli_fraction = 1.5"):
        load_scenario(_scenario(tmp_path, "bad", **{"cycle_slip_lli_fraction = 0.3": "cycle_slip_lli_fraction = 1.5"}))
