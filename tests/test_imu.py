"""IMU error model (eq. 9) statistics, with bounds set from the sample size."""


import numpy as np
import pytest
from scipy import stats

from fgnav.errors import FgnavInputError
from fgnav.sensors.imu import ImuSpec, allan_deviation, simulate_imu

DEG_H = np.radians(1.0) / 3600.0
UG = 9.80665e-6
ALPHA = 1e-6  # false-alarm probability of each statistical bound (seeds are fixed anyway)
Z = stats.norm.ppf(1 - ALPHA / 2)  # about 4.9


def _paper_spec(**over):
    base = dict(
        rate_hz=100.0,
        gyro_noise_sigma=1.0 * DEG_H,
        gyro_bias_sigma=0.1 * DEG_H,
        gyro_bias_tau_s=5400.0,
        gyro_range=np.radians(2.0),
        accel_noise_sigma=100 * UG,
        accel_bias_sigma=20 * UG,
        accel_bias_tau_s=5400.0,
        accel_resolution=10 * UG,
    )
    base.update(over)
    return ImuSpec(**base)


def _quiet(n, rate=100.0):
    t = np.arange(n) / rate
    return t, np.zeros((n, 3)), np.zeros((n, 3))


def _chi2_interval(dof):
    return stats.chi2.ppf(ALPHA / 2, dof) / dof, stats.chi2.ppf(1 - ALPHA / 2, dof) / dof


def test_white_noise_sample_variance_chi_square():
    n = 200_000
    spec = _paper_spec(gyro_bias_sigma=0.0, accel_bias_sigma=0.0, accel_resolution=0.0)
    out = simulate_imu(*_quiet(n), spec, np.random.default_rng(10))
    lo, hi = _chi2_interval(n - 1)
    for name, y, sigma in (("gyro", out.gyro, spec.gyro_noise_sigma), ("accel", out.accel, spec.accel_noise_sigma)):
        ratio = y.var(axis=0, ddof=1) / sigma**2
        assert np.all((ratio > lo) & (ratio < hi)), f"{name} s^2/sigma^2 = {ratio}, bounds [{lo:.4f}, {hi:.4f}]"


def test_markov_bias_stationary_variance_and_autocorrelation():
    # AR(1) with phi = exp(-dt/tau); bounds from the AR(1) sampling variances (Bartlett)
    rate, tau, n = 1.0, 20.0, 400_000
    spec = _paper_spec(rate_hz=rate, gyro_bias_sigma=1e-5, gyro_bias_tau_s=tau, gyro_noise_sigma=0.0)
    b = simulate_imu(*_quiet(n, rate), spec, np.random.default_rng(11)).gyro_bias
    phi = np.exp(-1.0 / tau)
    sigma2 = spec.gyro_bias_sigma**2
    var = b.var(axis=0)
    sd_var = sigma2 * np.sqrt(2.0 / n * (1 + phi**2) / (1 - phi**2))
    assert np.all(np.abs(var - sigma2) < Z * sd_var), f"variance {var} vs {sigma2} +- {Z * sd_var:.2e}"
    bc = b - b.mean(axis=0)
    for k in (1, 5, 20, 60):
        rho_hat = np.sum(bc[k:] * bc[:-k], axis=0) / np.sum(bc * bc, axis=0)
        rho = phi**k
        sd = np.sqrt(((1 + phi**2) * (1 - phi ** (2 * k)) / (1 - phi**2) - 2 * k * phi ** (2 * k)) / n)
        assert np.all(np.abs(rho_hat - rho) < Z * sd), (
            f"lag {k}: {rho_hat} vs exp(-k dt/tau) = {rho:.4f} +- {Z * sd:.4f}"
        )


def test_markov_bias_starts_stationary():
    # b_0 ~ N(0, sigma^2) across runs (one generator per run, as the simulator does)
    spec = _paper_spec(accel_resolution=0.0)
    starts = np.array([simulate_imu(*_quiet(2), spec, np.random.default_rng(s)).gyro_bias[0] for s in range(2000)])
    dof = starts.size
    lo, hi = _chi2_interval(dof)
    ratio = np.mean(starts**2) / spec.gyro_bias_sigma**2
    assert lo < ratio < hi, f"mean b0^2/sigma^2 = {ratio:.3f}, bounds [{lo:.3f}, {hi:.3f}]"


def test_allan_deviation_white_noise_slope_minus_half():
    # white rate noise: sigma_A(tau) = sigma / sqrt(rate tau); non-overlapping estimator has relative
    # variance about 3/K for K cluster differences (adjacent differences correlate at -1/2)
    n = 600_000
    spec = _paper_spec(gyro_bias_sigma=0.0)
    out = simulate_imu(*_quiet(n), spec, np.random.default_rng(12))
    m = np.array([1, 10, 100, 1000])
    tau, adev = allan_deviation(out.gyro, spec.rate_hz, m)
    expected = spec.gyro_noise_sigma / np.sqrt(spec.rate_hz * tau)
    k = n // m - 1
    rel_sd_adev = 0.5 * np.sqrt(3.0 / k)
    dev = adev / expected[:, None] - 1.0
    assert np.all(np.abs(dev) < Z * rel_sd_adev[:, None]), f"ADEV/expected - 1 = {dev}, bound {Z * rel_sd_adev}"
    slope = np.polyfit(np.log(tau), np.log(adev.mean(axis=1)), 1)[0]
    assert abs(slope + 0.5) < 0.02, f"log-log slope {slope:.3f}, expected -0.5"


def test_quantisation_step_and_half_step_error():
    res = 10 * UG
    n = 5000
    t = np.arange(n) / 100.0
    f = np.stack([np.linspace(-0.01, 0.01, n)] * 3, axis=1)
    spec = _paper_spec(accel_noise_sigma=0.0, accel_bias_sigma=0.0, accel_resolution=res)
    out = simulate_imu(t, np.zeros((n, 3)), f, spec, np.random.default_rng(13))
    steps = out.accel / res
    assert np.abs(steps - np.round(steps)).max() < 1e-6, "outputs are not multiples of the resolution"
    assert np.abs(out.accel - f).max() <= 0.5 * res * (1 + 1e-9), "quantisation error above half a step"
    assert np.unique(np.round(np.diff(out.accel[:, 0]) / res)).tolist() == [0.0, 1.0]
    # ramp over many steps: error uniform on [-res/2, res/2], variance res^2/12
    assert abs((out.accel - f).var() / (res**2 / 12) - 1) < 0.05


def test_gyro_saturates_at_range():
    n = 100
    t = np.arange(n) / 100.0
    w = np.zeros((n, 3))
    w[:, 0] = np.radians(3.0)
    w[:, 1] = -np.radians(5.0)
    w[:, 2] = np.radians(1.9)
    out = simulate_imu(t, w, np.zeros((n, 3)), _paper_spec(), np.random.default_rng(14))
    rng_ = np.radians(2.0)
    assert np.all(out.gyro[:, 0] == rng_) and np.all(out.gyro[:, 1] == -rng_)
    assert np.all(np.abs(out.gyro[:, 2] - np.radians(1.9)) < 1e-4)


def test_free_fall_accel_is_bias_plus_noise():
    # zero specific force: the scale/misalignment matrix multiplies zero, output = b + n
    n = 100_000
    spec = _paper_spec(accel_resolution=0.0, accel_scale_sigma=1e-3, accel_misalignment_sigma=1e-3)
    out = simulate_imu(*_quiet(n), spec, np.random.default_rng(15))
    resid = out.accel - out.accel_bias
    lo, hi = _chi2_interval(n)
    ratio = np.mean(resid**2, axis=0) / spec.accel_noise_sigma**2
    assert np.all((ratio > lo) & (ratio < hi)), f"(accel - bias) power / sigma^2 = {ratio}"


def test_scale_and_misalignment_fixed_per_run():
    n = 10
    t = np.arange(n) / 100.0
    spec = _paper_spec(gyro_noise_sigma=0.0, gyro_bias_sigma=0.0, gyro_scale_sigma=1e-3, gyro_misalignment_sigma=2e-3)
    w = np.random.default_rng(0).normal(size=(n, 3)) * 1e-2
    out = simulate_imu(t, w, np.zeros((n, 3)), spec, np.random.default_rng(16))
    np.testing.assert_allclose(out.gyro, w @ out.gyro_matrix.T, atol=1e-18)
    # across runs: diagonal of K - I has sd scale_sigma, off-diagonal sd misalignment_sigma
    ks = np.array(
        [simulate_imu(t, w, np.zeros((n, 3)), spec, np.random.default_rng(s)).gyro_matrix for s in range(1000)]
    ) - np.eye(3)
    diag = ks[:, [0, 1, 2], [0, 1, 2]].ravel()
    off = ks[:, ~np.eye(3, dtype=bool)].ravel()
    for vals, sigma in ((diag, 1e-3), (off, 2e-3)):
        lo, hi = _chi2_interval(vals.size)
        ratio = np.mean(vals**2) / sigma**2
        assert lo < ratio < hi, f"{ratio:.3f} not in [{lo:.3f}, {hi:.3f}]"


def test_error_sources_use_independent_streams():
    n = 1000
    base = simulate_imu(*_quiet(n), _paper_spec(), np.random.default_rng(17))
    other = simulate_imu(
        *_quiet(n), _paper_spec(accel_bias_sigma=0.0, gyro_scale_sigma=1e-4), np.random.default_rng(17)
    )
    np.testing.assert_array_equal(base.gyro, other.gyro)  # zero input: K does not show
    no_res = simulate_imu(*_quiet(n), _paper_spec(accel_resolution=0.0), np.random.default_rng(17))
    np.testing.assert_array_equal(no_res.gyro, base.gyro)
    np.testing.assert_array_equal(no_res.accel_bias, base.accel_bias)
    np.testing.assert_allclose(other.accel, np.round((no_res.accel - no_res.accel_bias) / (10 * UG)) * 10 * UG)


def test_bad_spec_and_input_are_errors():
    with pytest.raises(FgnavInputError, match="gyro_noise_sigma"):
        _paper_spec(gyro_noise_sigma=-1.0)
    with pytest.raises(FgnavInputError, match="uniformly"):
        simulate_imu(
            np.array([0.0, 0.01, 0.03]), np.zeros((3, 3)), np.zeros((3, 3)), _paper_spec(), np.random.default_rng(0)
        )
