"""The README's headline table, guarded on a 1500 s cut of the paper's outage scenario (all six methods through
the public pipeline: simulate_to_file -> the method registry's runs -> evaluate_estimate).

The cut: ``scenarios/lu2011_outage.toml`` for 1500 s, GNSS and star tracker out 0-300 s (the start, as in the
paper) and 900-1300 s (one 400 s outage), seed 1 (the reference cut of the project's checks).

Where each bound comes from:

- Accuracy references are the independent linear covariance analysis of the scenario quoted in the README
  (filter ~2.2 m / 20 mm/s / 2.4 arcsec roll and pitch, smoother ~1.0 m / 6 mm/s / 1.3 arcsec; the
  README's five-seed full-run RMS 2.16 m / 19.3 mm/s / 2.4, 2.3 arcsec and 1.06 m / 5.7 mm/s / 1.3, 1.2 arcsec
  agree). They are steady-state figures, so each is judged on a window where this cut is in steady state:
  the filter (``ekf``, ``isam2-online``) on 600-900 s (300 s after the start outage, the evaluation's
  ``signal_steady``), the smoothers (``ekf-rts``, ``batch``, ``isam2``) on 400-800 s (100 s clear of both
  outage edges, where the smoother has data on both sides; its sigma there is the analysis' 1.0 m).
- Uncertainty: the RMS of the estimator's own sigma over the window lies within a factor 2^(1/4) = 1.19 of the
  analysis figure: half-way (in log) to a covariance 2x too large or too small, so a 2x covariance error
  fails whatever the realisation (the sigmas hardly depend on the seed).
- Realised accuracy: the mean square error over the window, divided by the analysis figure squared, lies in
  the two-sided 99.8 % interval of chi2(k)/k, with k the effective number of independent samples of the
  error components in the window (see window_components: only 1-7 in 300-400 s, so this bound catches a
  gross loss, 3x and more; a window's realised RMS moves by 0.5-2x from seed to seed, see below).
- Consistency: the time-averaged NEES (3 dof) of position, velocity and attitude over the whole run lies in
  the 99.8 % chi-square bounds for the effective sample size of the NEES series (nees_bounds_effective).
  This fails if an estimator's errors double at unchanged sigma (NEES x4), and the uncertainty band fails
  if its covariance is 2x wrong: test_bounds_fail_on_halved_accuracy_and_2x_covariance checks both on this
  very run.
- Outage (README: the smoothers keep 0.04-0.31 of the filter's maximum per seed across the 800 s outage):
  the smoothers' maximum position error inside 900-1300 s is at most 0.3 of the EKF's and at most 5.8 m (the
  README's worst seed over the longer outage); the filter dead-reckons (accelerometer bias 20 ug: 0.5 b t^2 =
  16 m per axis at 1 sigma after 400 s), so its maximum exceeds 5 m; a 60 s fixed lag cannot bridge the
  outage, so its maximum is that of the filter about 60 s before the outage ends: (340/400)^2 = 0.72 of the
  EKF's for quadratic growth, 0.85 for linear; bound [0.6, 0.95].

Seed-to-seed spread measured on seeds 1-6 of this cut (one run at a time; realised RMS in the windows above):
- ``ekf`` (600-900 s): position 1.61-3.60 m, velocity 10.3-29.9 mm/s, roll 1.4-4.9, pitch 1.2-2.9 arcsec;
  its own sigma 2.09 m / 19.0 mm/s / 2.45, 2.43 arcsec on every seed (``isam2-online`` within 2 % of it).
- ``batch`` (400-800 s; ``ekf-rts`` and ``isam2`` within 3 % of it): position 0.57-1.36 m, velocity
  3.9-8.5 mm/s, roll 0.53-1.47, pitch 0.64-1.58 arcsec; its own sigma 1.02 m / 6.86 mm/s / 1.32, 1.31 arcsec.
- NEES over the run, all methods: position 1.6-5.0, velocity 1.9-5.9, attitude 1.6-5.2, against 99.8 %
  bounds of 0.6-1.7 (lower) and 4.8-8.1 (upper) for 4-17 effective samples.
- Outage maximum: ``ekf`` 16-41 m; smoothers 1.2-3.2 m, 0.03-0.20 of the EKF's; ``fixedlag`` 0.74-0.80 of it;
  ``isam2-online`` 0.95-1.00 of it.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from scenario_cuts import cut_scenario
from scipy.stats import chi2

from fgnav.evaluate.consistency import effective_samples, time_averaged_nees
from fgnav.evaluate.metrics import NavErrors, evaluate_estimate, nees_samples
from fgnav.methods import plan_runs, run_estimates
from fgnav.navconfig import NavConfig
from fgnav.runlog import read_runlog
from fgnav.sim import simulate_to_file

ARCSEC = np.pi / 180.0 / 3600.0
SEED = 1
DURATION_S = 1500.0
OUTAGES = ((0.0, 300.0), (900.0, 1300.0))
FILTERS = ("ekf", "isam2-online")
SMOOTHERS = ("ekf-rts", "batch", "isam2")
METHODS = ("ekf", "ekf-rts", "batch", "isam2", "isam2-online", "fixedlag")
FILTER_WINDOW = (600.0, 900.0)
SMOOTHER_WINDOW = (400.0, 800.0)
#: Covariance analysis of the scenario (README): RMS position (m), velocity (m/s), roll and pitch (rad).
ANALYSIS = {"filter": {"pos": 2.2, "vel": 0.020, "roll": 2.4 * ARCSEC, "pitch": 2.4 * ARCSEC},
            "smoother": {"pos": 1.0, "vel": 0.006, "roll": 1.3 * ARCSEC, "pitch": 1.3 * ARCSEC}}
SIGMA_BAND = 2.0 ** 0.25
ALPHA = 0.002
UNITS = {"pos": (1.0, "m"), "vel": (1e3, "mm/s"), "roll": (1 / ARCSEC, "arcsec"), "pitch": (1 / ARCSEC, "arcsec")}


def window_components(err: NavErrors, window: tuple[float, float]) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """(errors (N,k), sigmas (N,k), effective samples) in the window for position, velocity, roll and pitch.

    The effective samples come from the whole run after the start outage (t >= 300 s, errors normalised by
    their sigmas so that the series is about stationary), scaled to the window's length: a window of a few
    correlation times is too short to estimate its own correlation (its sample autocorrelation is biased toward
    zero, which overstates N_eff by 2-6x here)."""
    sel = (err.t >= window[0]) & (err.t < window[1])
    after_start = err.t >= OUTAGES[0][1]
    out = {}
    for key, e, sigma in (("pos", err.dr_eci, err.sigma_r), ("vel", err.dv_eci, err.sigma_v),
                          ("roll", err.datt[:, :1], err.sigma_att[:, :1]),
                          ("pitch", err.datt[:, 1:2], err.sigma_att[:, 1:2])):
        z = e[after_start] / sigma[after_start]
        k = sum(effective_samples(z[:, i]) for i in range(z.shape[1])) * np.count_nonzero(sel) / len(z)
        out[key] = (e[sel], sigma[sel], float(k))
    return out


def uncertainty_failures(method: str, parts: dict, reference: dict) -> list[str]:
    """The estimator's own RMS sigma against the covariance analysis, within a factor SIGMA_BAND."""
    out = []
    for key, (_, sigma, _) in parts.items():
        rms_sigma = float(np.sqrt(np.mean(np.sum(sigma**2, axis=1))))
        ratio = rms_sigma / reference[key]
        if not 1 / SIGMA_BAND <= ratio <= SIGMA_BAND:
            scale, unit = UNITS[key]
            out.append(f"{method} {key} sigma {rms_sigma * scale:.2f} {unit} is {ratio:.2f}x the covariance "
                       f"analysis' {reference[key] * scale:.2f} (band {1 / SIGMA_BAND:.2f}-{SIGMA_BAND:.2f})")
    return out


def accuracy_failures(method: str, parts: dict, reference: dict) -> list[str]:
    """Mean square error / analysis^2 inside the two-sided (1 - ALPHA) interval of chi2(k)/k, k = N_eff."""
    out = []
    for key, (e, _, k) in parts.items():
        ms = float(np.mean(np.sum(e**2, axis=1)))
        lo, hi = chi2.ppf(ALPHA / 2, k) / k, chi2.ppf(1 - ALPHA / 2, k) / k
        ratio = ms / reference[key] ** 2
        if not lo <= ratio <= hi:
            scale, unit = UNITS[key]
            out.append(f"{method} {key} RMS {np.sqrt(ms) * scale:.2f} {unit} against the covariance analysis' "
                       f"{reference[key] * scale:.2f}: (rms/ref)^2 = {ratio:.2f} outside [{lo:.2f}, {hi:.2f}] "
                       f"({k:.0f} effective samples)")
    return out


def nees_series(err: NavErrors) -> dict[str, np.ndarray]:
    """Per-sample NEES of position, velocity and attitude with the estimate's 3x3 covariance blocks."""
    blocks = err.cov_blocks
    return {"pos": nees_samples(err.dr_eci, blocks["pos"]), "vel": nees_samples(err.dv_eci, blocks["vel"]),
            "att": nees_samples(err.datt, blocks["att"])}


def nees_failures(method: str, series: dict[str, np.ndarray]) -> list[str]:
    """Time-averaged NEES of each block inside its (1 - ALPHA) chi-square bounds for its effective samples."""
    out = []
    for key, values in series.items():
        s = time_averaged_nees(values, dof=3, alpha=ALPHA)
        if not s["lower"] <= s["mean"] <= s["upper"]:
            out.append(f"{method} {key} NEES {s['mean']:.2f} outside [{s['lower']:.2f}, {s['upper']:.2f}] "
                       f"({s['n_eff']:.0f} effective samples)")
    return out


def outage_max(metrics: dict) -> float:
    """Maximum 3-D position error inside the 900-1300 s outage."""
    (item,) = [o for o in metrics["outages"] if o["start_s"] >= 800.0]
    return float(item["pos_max_in_outage_m"])


@pytest.fixture(scope="module")
def cut_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("readme_regression")
    scenario = cut_scenario(tmp, "lu2011_outage", DURATION_S, outages=OUTAGES, seed=SEED)
    run, _ = simulate_to_file(scenario, tmp / "run.h5")
    log = read_runlog(run)
    # the estimator runs as fgnav compare plans them (isam2 and fixedlag in one pass, ekf-rts yields ekf) in two
    # processes, the 2-core CI machine, longest first
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
        jobs = [pool.submit(run_estimates, name, run) for name in plan_runs(METHODS, NavConfig())]
        estimates = {m: est for job in jobs for m, est in job.result().items()}
    out = {}
    for method in METHODS:
        metrics, err, _ = evaluate_estimate(log, estimates[method])
        out[method] = (metrics, err)
    return out


@pytest.mark.parametrize("method", FILTERS + SMOOTHERS)
def test_uncertainty_matches_covariance_analysis(cut_run, method):
    kind, window = ("filter", FILTER_WINDOW) if method in FILTERS else ("smoother", SMOOTHER_WINDOW)
    failures = uncertainty_failures(method, window_components(cut_run[method][1], window), ANALYSIS[kind])
    assert not failures, "\n".join(failures)


@pytest.mark.parametrize("method", FILTERS + SMOOTHERS)
def test_accuracy_matches_covariance_analysis(cut_run, method):
    kind, window = ("filter", FILTER_WINDOW) if method in FILTERS else ("smoother", SMOOTHER_WINDOW)
    failures = accuracy_failures(method, window_components(cut_run[method][1], window), ANALYSIS[kind])
    assert not failures, "\n".join(failures)


@pytest.mark.parametrize("method", METHODS)
def test_nees_within_chi_square_bounds_of_effective_samples(cut_run, method):
    failures = nees_failures(method, nees_series(cut_run[method][1]))
    assert not failures, "\n".join(failures)


def test_fixed_lag_uncertainty_between_smoother_and_filter(cut_run):
    """README: fixed lag (60 s) 1.51 m / 13.3 mm/s between the smoother's 1.06 / 5.7 and the filter's 2.16 / 19.3;
    on the filter window its sigma lies strictly between the batch smoother's and the EKF's."""
    parts = {m: window_components(cut_run[m][1], FILTER_WINDOW) for m in ("batch", "fixedlag", "ekf")}
    for key in ("pos", "vel", "roll", "pitch"):
        rms = {m: float(np.sqrt(np.mean(np.sum(parts[m][key][1] ** 2, axis=1)))) for m in parts}
        assert rms["batch"] < rms["fixedlag"] < rms["ekf"], f"{key} sigma RMS {rms}"


def test_smoothers_bridge_the_outage_where_the_filter_dead_reckons(cut_run):
    ekf = outage_max(cut_run["ekf"][0])
    assert ekf > 5.0, f"EKF max position error in the outage {ekf:.1f} m: it should dead-reckon beyond 5 m"
    online = outage_max(cut_run["isam2-online"][0])
    assert 0.8 < online / ekf < 1.25, f"isam2-online outage max {online:.1f} m against the EKF's {ekf:.1f} m"
    for method in SMOOTHERS:
        smoothed = outage_max(cut_run[method][0])
        assert smoothed <= 0.3 * ekf and smoothed <= 5.8, (
            f"{method} outage max {smoothed:.1f} m against the EKF's {ekf:.1f} m (bounds 0.3x and 5.8 m)")
    lag = outage_max(cut_run["fixedlag"][0])
    assert 0.6 <= lag / ekf <= 0.95, f"fixedlag outage max {lag:.1f} m is {lag / ekf:.2f} of the EKF's (0.6-0.95)"


def test_bounds_fail_on_halved_accuracy_and_2x_covariance(cut_run):
    """The bounds above have the power they claim on this run: the batch smoother's errors doubled at unchanged
    sigma fail the accuracy or NEES bounds; its covariance scaled by 2 or 1/2 fails the uncertainty band, and
    so does the EKF's."""
    err = cut_run["batch"][1]
    series = {key: 4.0 * v for key, v in nees_series(err).items()}
    assert nees_failures("batch", series), "errors doubled at unchanged sigma pass the NEES bounds"
    for method, kind, window in (("batch", "smoother", SMOOTHER_WINDOW), ("ekf", "filter", FILTER_WINDOW)):
        parts = window_components(cut_run[method][1], window)
        for factor in (np.sqrt(2.0), 1 / np.sqrt(2.0)):
            scaled = {key: (e, factor * s, k) for key, (e, s, k) in parts.items()}
            failed = uncertainty_failures(method, scaled, ANALYSIS[kind])
            assert len(failed) == len(scaled), f"{method} covariance x{factor**2:.1f} passes: {failed}"
