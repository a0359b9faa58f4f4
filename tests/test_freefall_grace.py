"""GRACE-B, 2010-07-27: orbit determination from the satellite's own GPS code, against the CODE/Bernese
precise orbit (the shared data beside the repository; skipped without it).

The import recipe scenarios/grace_b_2010-07-27.toml names the files. The whole day is imported once; the
estimators run on its first three hours here (the full 00:00-12:00 figures come from
``fgnav compare scenarios/grace_b_2010-07-27.toml``). Bounds are the issue's targets for the whole window,
which the first three hours must meet too: from the code alone spp about 0.8-1.0 m, ekf <= 0.6 m, batch
<= 0.3 m; with the carrier phase ekf <= 0.25 m, batch <= 0.10 m (3-D RMS).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fgnav.baselines.ekf.orbit_filter import run_orbit_ekf
from fgnav.estimate import MeasKind, MeasStatus
from fgnav.evaluate.reference import read_reference
from fgnav.evaluate.reference_metrics import evaluate_against_reference
from fgnav.gnssobs.options import PhaseOptions
from fgnav.gnssobs.prepared import prepare_code
from fgnav.gnssobs.spp_method import run_spp
from fgnav.importer import build_runlog
from fgnav.recipe import read_recipe
from fgnav.runlog import ObsLog
from fgnav.smoother.options import SmootherOptions
from fgnav.smoother.orbit_batch import run_orbit_batch

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "scenarios" / "grace_b_2010-07-27.toml"
DATA = ROOT.parent / "shared" / "data" / "leo" / "grace_b_2010-07-27"
pytestmark = pytest.mark.skipif(not (DATA / "GRCB2080.10D").is_file(), reason="shared GRACE-B data absent")
CUT_S = 3 * 3600.0


@pytest.fixture(scope="module")
def recipe():
    return read_recipe(RECIPE)


@pytest.fixture(scope="module")
def day(recipe):
    return build_runlog(recipe.inputs)


@pytest.fixture(scope="module")
def first_hours(day):
    obs = day.obs
    keep = obs.t < CUT_S
    cut = ObsLog(t=obs.t[keep], t_tag=obs.t_tag[keep], system=obs.system[keep], prn=obs.prn[keep],
                 values={k: v[keep] for k, v in obs.values.items()}, lli={k: v[keep] for k, v in obs.lli.items()},
                 ssi={k: v[keep] for k, v in obs.ssi.items()}, spec=obs.spec, info=obs.info)
    return replace(day, obs=cut)


@pytest.fixture(scope="module")
def reference(recipe, day):
    return read_reference(recipe.reference, epoch_gps_s=day.epoch_gps_s)


@pytest.fixture(scope="module")
def estimates(recipe, first_hours):
    """The code alone (the carrier phase left out)."""
    orbit, spp = recipe.nav.options("orbit"), recipe.nav.options("spp")
    code_only = PhaseOptions(use="off")
    out = dict(run_spp(first_hours, spp, orbit))
    out.update(run_orbit_ekf(first_hours, recipe.nav.options("ekf"), orbit, spp, code_only))
    out.update(run_orbit_batch(first_hours, orbit, SmootherOptions(), spp, code_only))
    return out


@pytest.fixture(scope="module")
def phase_estimates(recipe, first_hours):
    """Code and carrier phase, the recipe's configuration (the phase is on by default)."""
    nav = recipe.nav
    orbit, spp, phase, arcs = (nav.options(s) for s in ("orbit", "spp", "phase", "arcs"))
    out = dict(run_orbit_ekf(first_hours, nav.options("ekf"), orbit, spp, phase, arcs))
    out.update(run_orbit_batch(first_hours, orbit, SmootherOptions(), spp, phase, arcs))
    return out


@pytest.mark.parametrize("method, bound_m", [("ekf", 0.25), ("batch", 0.10)])
def test_carrier_phase_orbit_accuracy_against_the_precise_orbit(phase_estimates, reference, method, bound_m):
    est = phase_estimates[method]
    assert est.attrs["carrier_phase"]
    metrics, _ = evaluate_against_reference(est, reference, "POD", window=(0.0, CUT_S))
    rms = metrics["all"]["pos_rms_m"][3]
    assert rms < bound_m, f"{method} with phase: 3-D RMS {rms:.3f} m over the first 3 h (bound {bound_m} m)"


def test_carrier_phase_residuals_are_centimetres_and_every_arc_has_its_ambiguity(phase_estimates):
    est = phase_estimates["batch"]
    mon = est.monitor
    phase = mon["meas_kind"] == MeasKind.CARRIER_PHASE
    used = phase & (mon["meas_status"] == MeasStatus.USED)
    assert np.count_nonzero(used) > 0.97 * np.count_nonzero(phase)
    # 4.5 cm against the POD orbit (the 15-min clock interpolation); the fit absorbs a little of it
    assert 0.02 < np.sqrt(np.mean(mon["meas_residual"][used] ** 2)) < 0.05
    arcs = np.unique(mon["meas_arc"][phase])
    sigma = np.asarray(est.attrs["ambiguity_sigma_m"])
    assert np.isfinite(sigma[arcs]).all() and np.median(sigma[arcs]) < 0.1


def test_import_keeps_every_record_and_finds_gps_time_tags(day):
    """8640 epochs of 10 s, 65,715 satellite rows, 30 PRNs; the BlackJack's epochs are GPS time already
    (its clock stays within 1 us), so the receive times are the tags."""
    obs = day.obs
    assert len(obs) == 65715 and np.unique(obs.t).size == 8640 and np.unique(obs.prn).size == 30
    assert obs.spec.time_tags == "gps" and np.array_equal(obs.t, obs.t_tag)
    assert obs.info["spp_clock_max_abs_s"] < 1e-6
    assert {"C1", "P1", "P2", "L1", "L2", "S1", "S2"} <= set(obs.values)


def test_the_biased_prn32_pass_is_screened_as_an_arc(day):
    """PRN 32 carries +15 m over its 10:25-11:00 pass; the arc screening removes that pass whole and no
    other arc of the day."""
    arcs = prepare_code(day).spp.arcs_excluded
    prn32 = [a for a in arcs if a[0] == 32]
    assert len(prn32) == 1
    prn, start, end, rows, median = prn32[0]
    assert 37000 < start < 38000 and 39000 < end < 40000 and 12.0 < median < 18.0 and rows > 150
    assert len(arcs) <= 2


@pytest.mark.parametrize("method, bound_m", [("spp", 1.1), ("ekf", 0.6), ("batch", 0.3)])
def test_orbit_accuracy_against_the_precise_orbit(estimates, reference, method, bound_m):
    metrics, _ = evaluate_against_reference(estimates[method], reference, "POD", window=(0.0, CUT_S))
    rms = metrics["all"]["pos_rms_m"][3]
    assert rms < bound_m, f"{method}: 3-D RMS {rms:.3f} m over the first 3 h (bound {bound_m} m)"


def test_dynamics_smooth_the_receiver(estimates, reference):
    rms = {m: evaluate_against_reference(e, reference, "POD", window=(0.0, CUT_S))[0]["all"]["pos_rms_m"][3]
           for m, e in estimates.items()}
    assert rms["batch"] < rms["ekf"] < rms["spp"]


def test_batch_uses_almost_every_code_row_and_reports_each(estimates):
    mon = estimates["batch"].monitor
    status = mon["meas_status"]
    used = np.count_nonzero(status == MeasStatus.USED) / status.size
    assert used > 0.97
    used_rows = status == MeasStatus.USED
    assert np.isfinite(mon["meas_elevation"][used_rows]).all() and np.isfinite(mon["meas_residual"][used_rows]).all()
    resid = mon["meas_residual"][status == MeasStatus.USED]
    assert 0.2 < np.std(resid) < 0.7


def test_rinex_clocks_replace_the_sp3_clocks_with_relativity(day):
    """A clock table (what --clk reads) made of the SP3's own 15-min clocks gives the same corrected ranges to
    the interpolation difference (linear against the SP3's cubic: centimetres); without the relativistic term
    -2 r.v / c^2 that the products exclude, the ranges would differ by metres."""
    from fgnav.gnss.rinex_clock import ClockTable
    from fgnav.gnssobs.satellites import SatelliteModel

    sp3 = day.precise_orbit
    t = np.repeat(sp3["time_gps_s"].astype(float), sp3["prn"].size)
    prn = np.tile(sp3["prn"], sp3["time_gps_s"].size)
    bias = sp3["clock_s"].reshape(-1)
    ok = np.isfinite(bias)
    table = ClockTable(t_gps_s=t[ok], prn=prn[ok], bias_s=bias[ok])
    rows = slice(0, 20000)
    obs_t, obs_prn = day.obs.t[rows], day.obs.prn[rows]
    r = np.tile([6.8e6, 0.0, 0.0], (obs_t.size, 1))
    with_sp3 = SatelliteModel(day, 0.0, float(obs_t.max())).transmit(obs_t, obs_prn, r)
    with_table = SatelliteModel(replace(day, clock_tables=table.to_datasets()), 0.0, float(obs_t.max())).transmit(
        obs_t, obs_prn, r)
    d = with_table.sat_clock_m - with_sp3.sat_clock_m
    d = d[np.isfinite(d)]
    assert d.size > 15000
    assert np.sqrt(np.mean(d**2)) < 0.05 and np.max(np.abs(d)) < 0.3


def _phase_residual_rms(log, reference, windup: bool, sign: float = 1.0) -> float:
    """RMS of GRACE-B's iono-free phase against the POD orbit after one clock per epoch and one constant per
    arc are removed (alternating means), with the wind-up modelled with ``sign`` or left out."""
    from fgnav.gnssobs.options import OrbitOptions
    from fgnav.gnssobs.phase import prepare_phase

    code = prepare_code(log, None, OrbitOptions(code_time_offset_s=1.7e-5))
    ph = prepare_phase(log, code, PhaseOptions(windup=windup))
    r, v = reference.at(ph.t)
    ok = np.flatnonzero(np.all(np.isfinite(r), axis=1))
    r_rows, v_rows = np.tile(r[ok[0]], (len(ph), 1)), np.tile(v[ok[0]], (len(ph), 1))
    r_rows[ok], v_rows[ok] = r[ok] - v[ok] * ph.dt_state[ok, None], v[ok]
    ph.refresh(code, r_rows, v_rows)
    rng = np.linalg.norm(ph.sat_pos - ph.antenna_positions(code, r_rows, v_rows), axis=1)
    res = (ph.y + (1.0 - sign) * ph.windup_m - rng)[ok]
    arc, epoch = ph.arc[ok], ph.epoch[ok]
    keep = np.isfinite(res)
    res, arc, epoch = res[keep], arc[keep], epoch[keep]
    clock = np.zeros(epoch.max() + 1)
    for _ in range(30):
        n = np.bincount(arc, res - clock[epoch]) / np.maximum(np.bincount(arc), 1)
        clock = np.bincount(epoch, res - n[arc], len(clock)) / np.maximum(np.bincount(epoch, minlength=len(clock)), 1)
    return float(np.sqrt(np.mean((res - n[arc] - clock[epoch]) ** 2)))


def test_phase_windup_with_its_sign_brings_the_phase_closer_to_the_precise_orbit(day, reference):
    """Over 00:00-12:00 the modelled wind-up lowers the phase residuals against the POD orbit and with its sign
    reversed raises them (a small effect on this geometry: centimetres of wind-up change per arc against the
    4.5 cm of the clock interpolation: 4.262 cm with it, 4.265 cm without, 4.291 cm reversed; over the first 3 h
    alone the order of the first two is not seen)."""
    with_windup = _phase_residual_rms(day, reference, True)
    without = _phase_residual_rms(day, reference, False)
    reversed_sign = _phase_residual_rms(day, reference, True, sign=-1.0)
    print(f"phase residual RMS: {with_windup:.5f} m with wind-up, {without:.5f} without, {reversed_sign:.5f} reversed")
    assert 0.03 < with_windup < 0.06
    assert with_windup < without < reversed_sign
