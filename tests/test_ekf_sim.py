"""The EKF on short run logs from the simulator (fgnav.sim): the paper's sensors, a 20x20 truth field."""


import numpy as np
import pytest
from scenario_cuts import cut_scenario, state_errors

from fgnav.baselines.ekf import run_ekf
from fgnav.runlog import read_runlog


@pytest.fixture(scope="module")
def outage_run(tmp_path_factory):
    from fgnav.sim import simulate_to_file

    tmp = tmp_path_factory.mktemp("ekf_sim")
    path, _ = simulate_to_file(cut_scenario(tmp, "lu2011_continuous", 500.0, [(200.0, 350.0)], seed=5), tmp / "run.h5")
    out = run_ekf(path, rts=True)
    return read_runlog(path), out["ekf"], out["ekf-rts"]


def test_consistent_through_outage(outage_run):
    """With a 150 s GNSS + star outage, >= 97 % of errors per axis stay inside the filter's 3 sigma (outside
    the first 100 s of convergence), and the position sigma grows during the outage then recovers."""
    log, ekf, _ = outage_run
    dr, dv, dth = state_errors(ekf, log)
    late = ekf.t >= 100.0
    for name, e, s in (("position", dr, ekf.sigma_r), ("velocity", dv, ekf.sigma_v),
                       ("attitude", dth, ekf.sigma_att)):
        frac = np.mean(np.abs(e[late]) < 3 * s[late])
        assert frac >= 0.97, f"{name}: {frac:.3f} of errors within 3 sigma, bound 0.97"
    s3 = np.linalg.norm(ekf.sigma_r, axis=1)
    at = {t: s3[np.flatnonzero(ekf.t == t)[0]] for t in (199.0, 349.0, 400.0)}
    assert at[349.0] > 2 * at[199.0], f"sigma did not grow over the outage: {at}"
    assert at[400.0] < 0.5 * at[349.0], f"sigma did not recover after the outage: {at}"
    mon = ekf.monitor
    out = (mon["t"] >= 200.0) & (mon["t"] < 350.0)
    assert np.all(mon["n_gnss_used"][out] == 0) and np.all(mon["star_used"][out] == 0)
    assert np.all(mon["n_gnss_used"][~out & (mon["t"] > 0)] >= 4)


def test_reconverges_after_outage(outage_run):
    """50 s after the outage the 3-D position error is back below 10 m and the velocity below 0.2 m/s."""
    log, ekf, _ = outage_run
    dr, dv, _ = state_errors(ekf, log)
    after = ekf.t >= 400.0
    pos = np.max(np.linalg.norm(dr[after], axis=1))
    vel = np.max(np.linalg.norm(dv[after], axis=1))
    assert pos < 10.0, f"position error {pos:.2f} m 50 s after the outage, bound 10 m"
    assert vel < 0.2, f"velocity error {vel:.3f} m/s 50 s after the outage, bound 0.2 m/s"


def test_rts_bridges_outage(outage_run):
    """The smoother's position error inside the outage is well below the filter's."""
    log, ekf, rts = outage_run
    inside = (ekf.t >= 200.0) & (ekf.t < 350.0)
    f = np.sqrt(np.mean(np.sum(state_errors(ekf, log)[0][inside] ** 2, axis=1)))
    s = np.sqrt(np.mean(np.sum(state_errors(rts, log)[0][inside] ** 2, axis=1)))
    assert s < 0.7 * f, f"RTS position RMS in the outage {s:.2f} m vs filter {f:.2f} m, bound 0.7x"


def test_runs_without_truth(tmp_path, outage_run):
    """A run log without /truth gives the same estimate (the filter never reads the truth)."""
    import h5py

    log, ekf, _ = outage_run
    src = log.path
    dst = tmp_path / "no_truth.h5"
    with h5py.File(src, "r") as a, h5py.File(dst, "w") as b:
        for key, value in a.attrs.items():
            b.attrs[key] = value
        for name in a:
            if name != "truth":
                a.copy(name, b)
    est = run_ekf(dst)["ekf"]
    assert np.array_equal(est.r_eci, ekf.r_eci)
