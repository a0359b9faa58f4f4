"""Free-fall orbit determination on simulated GPS-only logs, against the simulator's truth.

The code alone (the carrier phase of the log left out). The scenario (scenarios/leo_gps_only.toml cut to one
hour): a GRACE-like orbit, dual-frequency code in
receiver time with millisecond clock steps, a topside ionosphere, P1-C1 biases, drag in the truth. The
estimators are told the truth's gravity model (degree 20, no tides) and the simulated code noise
(sigma = 0.1 m / sin e per signal, 2.98x in the iono-free combination, white); what they must get right
alone is everything else: light time, clocks, ionosphere-free code with the biases, the antenna offset
rotated by the attitude, the receiver-time correction, and dynamics with empirical accelerations that
absorb the drag (2e-7 m/s^2 along track for the scenario's 200 kg/m^2 at 455 km).
"""

from __future__ import annotations

import numpy as np
import pytest
from scenario_cuts import cut_scenario

from fgnav.baselines.ekf.orbit_filter import run_orbit_ekf
from fgnav.evaluate.consistency import effective_samples, nees_bounds_effective
from fgnav.evaluate.metrics import navigation_errors, nees_samples
from fgnav.gnssobs.options import OrbitOptions, PhaseOptions
from fgnav.gnssobs.spp import SppOptions
from fgnav.gnssobs.spp_method import run_spp
from fgnav.runlog import read_runlog
from fgnav.sim import simulate_to_file
from fgnav.smoother.options import SmootherOptions
from fgnav.smoother.orbit_batch import run_orbit_batch
from fgnav.smoother.orbit_incremental import run_orbit_fixedlag, run_orbit_isam2

ORBIT = OrbitOptions(geopotential_degree=20, solid_tides=False, empirical_sigma_along=3e-7, code_correlation_s=0.0)
SPP = SppOptions(sigma_floor=1e-3, sigma_horizon=0.298)
#: The code alone (the log also has carrier phase: tests/test_freefall_phase_simulated.py).
CODE_ONLY = PhaseOptions(use="off")


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("freefall")
    scenario = cut_scenario(tmp, "leo_gps_only", 3600.0)
    path = tmp / "run.h5"
    simulate_to_file(scenario, path)
    return read_runlog(path)


@pytest.fixture(scope="module")
def estimates(sim_log):
    out = dict(run_spp(sim_log, SPP, ORBIT))
    out.update(run_orbit_ekf(sim_log, None, ORBIT, SPP, CODE_ONLY, rts=True))
    out.update(run_orbit_batch(sim_log, ORBIT, SmootherOptions(), SPP, CODE_ONLY))
    out.update(run_orbit_isam2(sim_log, ORBIT, None, SPP, CODE_ONLY))
    out.update(run_orbit_fixedlag(sim_log, ORBIT, None, SPP, CODE_ONLY))
    return out


def _position_nees(log, est):
    err = navigation_errors(log, est)
    return nees_samples(err.dr_eci, err.cov_blocks["pos"]), err


def test_the_log_is_gps_only_in_receiver_time(sim_log):
    assert sim_log.imu is None and sim_log.star is None and sim_log.obs is not None
    offset = sim_log.obs.t_tag - sim_log.obs.t
    assert sim_log.obs.spec.time_tags == "receiver" and np.max(np.abs(offset)) > 1e-5


@pytest.mark.parametrize("method", ["spp", "ekf", "ekf-rts", "batch", "isam2", "isam2-online", "fixedlag"])
def test_position_errors_are_within_their_own_sigmas(sim_log, estimates, method):
    """Time-averaged position NEES inside the two-sided 95 % bounds of its effective sample size: the
    covariance each method reports is the one its errors have."""
    nees, err = _position_nees(sim_log, estimates[method])
    nees = nees[np.isfinite(nees)]
    assert nees.size > 300 and err.n_unmatched < 5
    lo, hi = nees_bounds_effective(effective_samples(nees), 3)
    assert lo <= float(np.mean(nees)) <= hi, f"{method}: NEES {np.mean(nees):.2f} outside [{lo:.2f}, {hi:.2f}]"


def test_dynamics_beat_the_receiver_alone(sim_log, estimates):
    rms = {m: float(np.sqrt(np.mean(np.sum(navigation_errors(sim_log, e).dr_eci ** 2, axis=1))))
           for m, e in estimates.items()}
    assert 0.5 < rms["spp"] < 2.0
    assert rms["ekf"] < rms["spp"] / 3 and rms["batch"] < rms["spp"] / 8
    assert rms["batch"] < rms["ekf"]
    # online estimates sit between the filter and the smoother: the fixed lag with 60 s of data after each state
    assert rms["batch"] < rms["fixedlag"] < rms["isam2-online"] < rms["spp"] / 3


@pytest.mark.parametrize("other", ["ekf-rts", "isam2"])
def test_the_smoothers_agree_on_a_near_linear_problem(estimates, other):
    """Gauss-Newton to convergence, the filter's RTS pass and the final iSAM2 solution (linearised once, at
    the online predictions) solve the same linear-Gaussian problem to first order: their trajectories agree
    far inside the batch's sigma."""
    b, r = estimates["batch"], estimates[other]
    common, ib, ir = np.intersect1d(b.t, r.t, return_indices=True)
    assert common.size > 300
    diff = np.linalg.norm(b.r_eci[ib] - r.r_eci[ir], axis=1)
    sigma = np.linalg.norm(b.sigma_r[ib], axis=1)
    assert np.sqrt(np.mean(diff**2)) < 0.2 * np.sqrt(np.mean(sigma**2))


def test_the_receiver_clock_is_recovered(sim_log, estimates):
    """The estimated clock (m) follows the simulated steered receiver clock to the code noise level."""
    err = navigation_errors(sim_log, estimates["batch"])
    assert np.sqrt(np.mean(err.dclock**2)) < 0.5


def test_compare_flies_a_gps_only_scenario_with_the_free_fall_methods(tmp_path):
    """``fgnav compare`` on a GPS-only scenario picks spp and the free-fall estimators by itself and judges
    them against the simulator's truth (between its samples: the receive times are off its 1 Hz grid)."""
    import json

    from fgnav.cli import main

    scenario = cut_scenario(tmp_path, "leo_gps_only", 600.0)
    out = tmp_path / "out"
    assert main(["compare", str(scenario), "-o", str(out), "-q", "--jobs", "1"]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert set(doc["methods"]) == {"spp", "ekf", "ekf-rts", "batch", "isam2", "isam2-online", "fixedlag"}
    for method, metrics in doc["methods"].items():
        assert metrics["all"]["pos_rms_m"][3] < 3.0, method
    assert (out / "report.html").stat().st_size > 10_000



def test_the_batch_recovers_the_antenna_offset_it_was_not_told(sim_log):
    """The simulated antenna sits 0.45 m along body -z (nadir-pointing LVLH: the zenith side). Told 0 instead and
    asked to estimate it, the batch finds the radial offset within three of its sigmas; the along-track axis
    stays at its prior (an along-track offset of the antenna is an along-track shift of the orbit, which the
    code cannot tell from a time shift)."""
    from dataclasses import replace as with_values

    obs = with_values(sim_log.obs, spec=with_values(sim_log.obs.spec, antenna_offset_b=np.zeros(3)))
    log = with_values(sim_log, obs=obs)
    orbit = with_values(ORBIT, estimate_antenna_offset=True, antenna_offset_sigma_m=1.0)
    est = run_orbit_batch(log, orbit, SmootherOptions(), SPP, CODE_ONLY)["batch"]
    offset, sigma = np.array(est.attrs["antenna_offset_b"]), np.array(est.attrs["antenna_offset_sigma_b"])
    assert sigma[2] < 0.1 and abs(offset[2] - (-0.45)) < 3 * sigma[2]
    assert abs(offset[1]) < 3 * sigma[1]
    assert sigma[0] > 0.5
