"""Scenario -> run log: the truth simulator.

A run is a pure function of (scenario, seed): one ``numpy.random.SeedSequence`` per run, and every
stochastic source draws from its own child stream (fixed slots below), so adding a sensor never changes
another sensor's noise. Order of work: the burns' magnitude errors, truth orbit (20x20 field, the
``[[burn]]`` thrust integrated piecewise between burn edges: :mod:`fgnav.thrust`), truth attitude (the
``[attitude]`` profile, LVLH hold, inertial or Sun pointing, with the ``[[slew]]`` eigen-axis turns:
:mod:`fgnav.attitude_profiles`), IMU (eq. 9; the thrust is sensed, f_b = R_bi a_nongrav), star tracker (no
frame while |w| exceeds ``[star_tracker].max_rate_deg_per_s``), GNSS receiver (eqs. 1-2), each sensor followed
by the scenario's [[fault]] tables of that sensor (:mod:`fgnav.faults`), GNSS observation records
(dual-frequency code, carrier phase with arcs, slips and wind-up, Doppler, C/N0: :mod:`fgnav.gnss.observables`;
the phase's arcs, slips and wind-up go to ``/truth``), outages (rows removed), the navigation system's initial
estimate.

Sensors are switched off by leaving their table out or ``enabled = false``. With an IMU the truth is sampled at the
IMU rate (or every ``[run].truth_step_s``); without one (a free-flying GPS-only satellite) at
``[run].truth_rate_hz``. The run log gets ``/gnss`` (single-frequency pseudoranges) when the IMU estimators need it
(an IMU, or no observation records) and ``/obs`` with ``/gnss/products`` (zero antenna offsets, the drawn P1-C1
biases, the P1-P2 biases of the broadcast T_GD) when ``[gnss.observations]`` is on. The simulated attitude is the
LVLH hold (body z nadir, y against the orbit normal) plus the scenario's fixed offset by default: ``/obs`` names it
``attitude_model = "lvlh"`` (exact when ``[attitude].offset_rpy_deg`` is zero and nothing slews). Burns and slews
are written to ``/truth/burns`` (start_s, end_s, delta_v_mps) and ``/truth/slews`` (start_s, end_s, angle_rad).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgnav import attitude as att
from fgnav import faults, runlog
from fgnav.config import Scenario, load_scenario
from fgnav.errors import FgnavInputError
from fgnav.runlog import GnssLog, ImuLog, InitialState, ObsLog, RunLog, StarLog, StarVectorLog, Truth, write_runlog

# Child-stream slots of the run's SeedSequence. Append new sources at the end; never reorder.
_STREAM_INITIAL, _STREAM_IMU, _STREAM_STAR, _STREAM_GNSS, _STREAM_STAR_IMAGE, _STREAM_OBS, _STREAM_OBS_CLOCK = range(7)
_STREAM_FAULTS = 7  # [[fault]] tables: table i draws from child i of this stream (fgnav.faults)
_STREAM_BURN = 8  # the burns' magnitude errors, one standard normal per [[burn]] in table order
_N_STREAMS = 9  # spawn(n) children are prefix-stable: growing n keeps the earlier slots' streams


@dataclass
class SimulationSummary:
    """What the simulator made, for the one-line summary."""

    n_imu: int
    n_gnss: int
    n_star: int
    n_obs: int
    sats_in_view: tuple[float, float, float]
    wall_time_s: float
    stage_times_s: dict


def _in_windows(t: np.ndarray, windows: list[tuple[float, float]]) -> np.ndarray:
    """True where t lies inside any [start, end) window."""
    out = np.zeros(t.shape, dtype=bool)
    for start, end in windows:
        out |= (t >= start) & (t < end)
    return out


def _sample_times(duration_s: float, rate_hz: float, imu_rate_hz: float) -> np.ndarray:
    """Sensor epochs on the truth grid (the IMU's, or the truth rate without IMU; the sensor rate must divide it)."""
    ratio = imu_rate_hz / rate_hz
    if abs(ratio - round(ratio)) > 1e-9:
        raise FgnavInputError(f"sensor rate {rate_hz:g} Hz must divide the IMU (or truth) rate {imu_rate_hz:g} Hz")
    step = int(round(ratio))
    n_imu = int(round(duration_s * imu_rate_hz))
    return np.arange(0, n_imu + 1, step) / imu_rate_hz


def _imu_spec(sc: Scenario):
    from fgnav.sensors.imu import ImuSpec

    v = sc.imu.values
    return ImuSpec(
        rate_hz=v["rate_hz"], gyro_noise_sigma=v["gyro_noise_sigma"], gyro_bias_sigma=v["gyro_bias_sigma"],
        gyro_bias_tau_s=v["gyro_bias_tau_s"], gyro_range=v["gyro_range"], gyro_scale_sigma=v["gyro_scale_sigma"],
        gyro_misalignment_sigma=v["gyro_misalignment_sigma"], gyro_resolution=v["gyro_resolution"],
        accel_noise_sigma=v["accel_noise_sigma"], accel_bias_sigma=v["accel_bias_sigma"],
        accel_bias_tau_s=v["accel_bias_tau_s"], accel_resolution=v["accel_resolution"],
        accel_range=v["accel_range"], accel_scale_sigma=v["accel_scale_sigma"],
        accel_misalignment_sigma=v["accel_misalignment_sigma"],
    )


def _star_spec(sc: Scenario):
    from fgnav.sensors.startracker import StarTrackerSpec

    s = sc.star_tracker
    q_bs = att.rotmat_to_quat(att.euler_rpy_to_rotmat(np.asarray(s.mount_rpy)))
    return StarTrackerSpec(
        rate_hz=s.rate_hz, sigma_cross=s.sigma_cross, sigma_roll=s.sigma_roll, q_bs=q_bs,
        sun_exclusion=s.sun_exclusion, earth_exclusion=s.earth_exclusion, max_rate=s.max_rate,
    )


def resolve_constellation(sc: Scenario, epoch_gps_s: int):
    """The scenario's GPS satellite source: the built-in constellation, a RINEX nav file or an SP3 file."""
    from fgnav.gnss.constellation import builtin_constellation

    name = sc.gnss.constellation
    if name == "builtin":
        return builtin_constellation(epoch_gps_s), "builtin"
    path = Path(name)
    if not path.is_absolute():
        path = (sc.path.parent / path).resolve()
    if not path.is_file():
        raise FgnavInputError(f"{sc.path}: [gnss].constellation = {name!r}: file not found ({path})")
    lowered = path.name.lower()
    if lowered.endswith((".sp3", ".sp3.gz", ".eph")):
        from fgnav.gnss.sp3 import read_sp3

        return read_sp3(path), f"sp3:{path.name}"
    from fgnav.gnss.ephemeris import BroadcastEphemeris
    from fgnav.gnss.rinex import read_rinex_nav

    return BroadcastEphemeris(read_rinex_nav(path)), f"rinex:{path.name}"


def build_runlog(sc: Scenario, seed: int | None = None, progress: bool = False) -> tuple[RunLog, SimulationSummary]:
    """Simulate the scenario (with ``seed`` overriding the scenario's) and return the run log in memory."""
    from fgnav.frames import EarthOrientation
    from fgnav.orbit import propagate_truth
    from fgnav.sensors.imu import simulate_imu
    from fgnav.sensors.startracker import simulate_star_tracker

    seed = int(sc.run.seed if seed is None else seed)
    streams = np.random.SeedSequence(seed).spawn(_N_STREAMS)
    epoch = sc.epoch_gps_s
    duration = sc.run.duration_s
    imu_rate = sc.imu.rate_hz if sc.imu.enabled else sc.run.truth_rate_hz
    stage = {}
    t0 = time.perf_counter()
    bar = _Progress(progress, ["orbit", "attitude", "imu", "star", "gnss", "obs", "write"])
    fault_rngs = faults.fault_generators(streams[_STREAM_FAULTS], sc.faults)
    fault_rows = []

    n_imu = int(round(duration * imu_rate))
    t_imu = np.arange(n_imu + 1) / imu_rate
    earth = EarthOrientation(epoch, -1.0, duration + 1.0)
    burns, burn_truth = _burns(sc, np.random.default_rng(streams[_STREAM_BURN]))
    orbit = propagate_truth(epoch, np.asarray(sc.orbit.r0_eci), np.asarray(sc.orbit.v0_eci), t_imu,
                            gravity=sc.orbit.gravity, degree=sc.orbit.gravity_degree,
                            # The scenario's ballistic coefficient is m / (C_D A) in kg/m^2; the drag model takes
                            # its inverse C_D A / m (m^2/kg).
                            drag=({"ballistic_coefficient": 1.0 / sc.orbit.ballistic_coefficient}
                                  if sc.orbit.drag else None), earth=earth,
                            third_body=sc.orbit.third_body,
                            srp=({"cr_area_over_mass": sc.orbit.srp_cr_area_over_mass}
                                 if sc.orbit.srp_cr_area_over_mass > 0 else None), burns=burns)
    stage["orbit"] = time.perf_counter() - t0
    bar.step("attitude")

    t1 = time.perf_counter()
    if sc.attitude.mode == "lvlh" and not sc.slews:
        q_ib, w_ib_b = att.lvlh_hold(orbit.r_eci, orbit.v_eci, orbit.a_eci, np.asarray(sc.attitude.offset_rpy))
        slew_truth = None
    else:
        q_ib, w_ib_b, slew_truth = _truth_attitude(sc, t_imu, orbit)
    stage["attitude"] = time.perf_counter() - t1
    bar.step("imu")

    t1 = time.perf_counter()
    imu = None
    if sc.imu.enabled:
        rot_bi = np.swapaxes(att.quat_to_rotmat(q_ib), 1, 2)
        f_b = np.einsum("nij,nj->ni", rot_bi, orbit.a_nongrav_eci)
        imu = simulate_imu(t_imu, w_ib_b, f_b, _imu_spec(sc), np.random.default_rng(streams[_STREAM_IMU]))
        imu, rows = faults.corrupt_imu(sc.faults, t_imu, imu, fault_rngs)
        fault_rows += rows
    stage["imu"] = time.perf_counter() - t1
    bar.step("star")

    t1 = time.perf_counter()
    star_log = None
    star_vectors = None
    image_stats = {}
    if sc.star_tracker.enabled:
        t_star = _sample_times(duration, sc.star_tracker.rate_hz, imu_rate)
        idx = np.rint(t_star * imu_rate).astype(np.int64)
        star_spec = _star_spec(sc)
        if sc.star_tracker.model == "image":
            from fgnav.starimage.spec import StarCameraSpec
            from fgnav.starimage.tracker import simulate_star_images

            keep = ~_in_windows(t_star, sc.outage_windows("star_tracker"))
            if star_spec.max_rate:
                keep &= np.linalg.norm(w_ib_b[idx], axis=-1) <= star_spec.max_rate
            camera = StarCameraSpec.from_config(sc.star_camera, star_spec.q_bs)
            images = simulate_star_images(t_star[keep], q_ib[idx[keep]], orbit.r_eci[idx[keep]], camera,
                                          np.random.default_rng(streams[_STREAM_STAR_IMAGE]), epoch)
            t_meas, q_meas = images["star"]["t"], images["star"]["q_ib"]
            star_cov = images["star"].get("cov")
            star_vectors = StarVectorLog.from_arrays(None, images["star_vectors"])
            image_stats = {k: v for k, v in images.get("stats", {}).items() if np.isscalar(v)}
            sigma_cross = float(images["attrs"]["sigma_cross"])
            sigma_roll = float(images["attrs"]["sigma_roll"])
        else:
            t_meas, q_meas = simulate_star_tracker(
                t_star, q_ib[idx], star_spec, np.random.default_rng(streams[_STREAM_STAR]),
                r_eci=orbit.r_eci[idx], epoch_gps_s=epoch, w_ib_b=w_ib_b[idx])
            keep = ~_in_windows(t_meas, sc.outage_windows("star_tracker"))
            t_meas, q_meas = t_meas[keep], q_meas[keep]
            t_meas, q_meas, rows = faults.corrupt_star(sc.faults, t_meas, q_meas, star_spec.q_bs, fault_rngs)
            fault_rows += rows
            star_cov = None
            sigma_cross, sigma_roll = sc.star_tracker.sigma_cross, sc.star_tracker.sigma_roll
        star_log = StarLog(
            t=t_meas, q_ib=q_meas, cov=star_cov,
            spec=runlog.StarSpec(rate_hz=sc.star_tracker.rate_hz, sigma_cross=sigma_cross, sigma_roll=sigma_roll,
                                 q_bs=np.asarray(star_spec.q_bs)),
            info={"model": sc.star_tracker.model, **{f"image_{k}": v for k, v in image_stats.items()}})
    stage["star"] = time.perf_counter() - t1
    bar.step("gnss")

    t1 = time.perf_counter()
    source, source_name = resolve_constellation(sc, epoch) if sc.gnss.enabled else (None, "")
    gnss_log, clock_bias, clock_drift, sats_in_view = _simulate_gnss(
        sc, epoch, t_imu, imu_rate, orbit, q_ib, w_ib_b, earth, source, source_name,
        np.random.default_rng(streams[_STREAM_GNSS]), fault_rngs, fault_rows)
    stage["gnss"] = time.perf_counter() - t1
    bar.step("obs")

    t1 = time.perf_counter()
    obs_log = products = phase_truth = None
    if sc.observations.enabled:
        if gnss_log is None:
            from fgnav.gnss.receiver import simulate_clock

            clock_bias, clock_drift = simulate_clock(t_imu, _gnss_spec(sc),
                                                     np.random.default_rng(streams[_STREAM_OBS_CLOCK]))
        obs_log, products, clock_bias, phase_truth = _simulate_observations(
            sc, epoch, t_imu, orbit, q_ib, w_ib_b, clock_bias, clock_drift, earth, source,
            np.random.default_rng(streams[_STREAM_OBS]))
        counts = np.unique(obs_log.t, return_counts=True)[1]
        if gnss_log is None and counts.size:
            sats_in_view = (float(counts.min()), float(counts.mean()), float(counts.max()))
    stage["obs"] = time.perf_counter() - t1
    bar.step("write")

    ephemeris, precise, eph_attrs = _ephemeris_datasets(source, source_name)
    initial = _initial_estimate(sc, orbit, q_ib, clock_bias, clock_drift,
                                np.random.default_rng(streams[_STREAM_INITIAL]))
    zeros = np.zeros((len(t_imu), 3))
    every = _truth_rows(sc, imu_rate, len(t_imu))
    truth = Truth(t=t_imu[every], r_eci=orbit.r_eci[every], v_eci=orbit.v_eci[every], q_ib=q_ib[every],
                  w_ib_b=w_ib_b[every], gyro_bias=(zeros if imu is None else imu.gyro_bias)[every],
                  accel_bias=(zeros if imu is None else imu.accel_bias)[every], clock_bias=clock_bias[every],
                  clock_drift=clock_drift[every],
                  extra={**(phase_truth or {}), **faults.truth_tables(sc.faults, fault_rows), **burn_truth,
                         **(slew_truth or {}), **_imu_calibration_truth(imu)})
    imu_log = None
    if imu is not None:
        imu_spec_log = runlog.ImuSpec(
            rate_hz=imu_rate, gyro_noise_sigma=sc.imu.gyro_noise_sigma, accel_noise_sigma=sc.imu.accel_noise_sigma,
            gyro_bias_sigma=sc.imu.gyro_bias_sigma, gyro_bias_tau_s=sc.imu.gyro_bias_tau_s,
            accel_bias_sigma=sc.imu.accel_bias_sigma, accel_bias_tau_s=sc.imu.accel_bias_tau_s,
            gyro_range=sc.imu.gyro_range, accel_resolution=sc.imu.accel_resolution)
        imu_log = ImuLog(t=t_imu, gyro=imu.gyro, accel=imu.accel, spec=imu_spec_log)
    log = RunLog(
        epoch_gps_s=epoch, initial=initial, imu=imu_log,
        gnss=gnss_log, ephemeris=ephemeris, ephemeris_attrs=eph_attrs, precise_orbit=precise,
        products=products, obs=obs_log,
        star=star_log, star_vectors=star_vectors, truth=truth,
        attrs={"scenario": sc.text, "scenario_path": str(sc.path), "scenario_name": sc.run.name, "seed": seed,
               "duration_s": duration, "simulator": "fgnav.sim"},
    )
    summary = SimulationSummary(
        n_imu=0 if imu is None else len(t_imu), n_gnss=0 if gnss_log is None else len(gnss_log.t),
        n_star=0 if star_log is None else len(star_log.t), n_obs=0 if obs_log is None else len(obs_log),
        sats_in_view=sats_in_view,
        wall_time_s=time.perf_counter() - t0, stage_times_s=stage)
    bar.close()
    return log, summary


def _truth_rows(sc: Scenario, grid_rate_hz: float, n: int) -> slice:
    """The samples of the simulation grid written as truth: all, or every ``[run].truth_step_s`` (a whole number
    of grid steps, else an error naming the key), always including the last."""
    step = sc.run.truth_step_s
    if not step > 0 or not sc.imu.enabled:
        return slice(None)
    m = int(round(step * grid_rate_hz))
    if m < 1 or abs(m / grid_rate_hz - step) > 1e-9 * max(step, 1.0):
        raise FgnavInputError(f"{sc.path}: [run].truth_step_s = {step!r}: must be a whole number of IMU steps "
                              f"(1/{grid_rate_hz:g} s)")
    if (n - 1) % m:
        raise FgnavInputError(f"{sc.path}: [run].truth_step_s = {step!r}: must divide [run].duration_s = "
                              f"{sc.run.duration_s!r}")
    return slice(None, None, m)


def _burns(sc: Scenario, rng: np.random.Generator):
    """The scenario's [[burn]] tables as thrust windows, each magnitude scaled by (1 + e), e ~ N(0, sigma^2)
    drawn from the burn stream in table order; with the /truth/burns table (start_s, end_s, delta_v_mps)."""
    from fgnav.thrust import Burn

    z = rng.standard_normal(len(sc.burns))
    burns = [Burn(b.start_s, b.start_s + b.duration_s,
                  tuple((1.0 + b.magnitude_error_sigma * z_k) * np.asarray(b.accel)), b.frame)
             for b, z_k in zip(sc.burns, z, strict=True)]
    if not burns:
        return [], {}
    return burns, {"burns": {"start_s": np.array([b.start_s for b in burns]),
                             "end_s": np.array([b.end_s for b in burns]),
                             "delta_v_mps": np.array([b.delta_v_mps for b in burns])}}


def _truth_attitude(sc: Scenario, t: np.ndarray, orbit):
    """The [attitude] profile with the [[slew]] tables flown on it: (q_ib, w_ib_b, /truth/slews table or None)."""
    from fgnav.attitude_profiles import SlewRequest, apply_slews, attitude_profile

    a = sc.attitude
    made = {}

    def profile(mode: str, q_inertial=None):
        q_inertial = q_inertial if q_inertial is not None else a.inertial_q_ib
        if (mode, q_inertial) not in made:
            made[mode, q_inertial] = attitude_profile(mode, t, orbit.r_eci, orbit.v_eci, orbit.a_eci, sc.epoch_gps_s,
                                                      a.offset_rpy, q_inertial, a.sun_axis_b)
        return made[mode, q_inertial]

    q, w = profile(a.mode)
    if not sc.slews:
        return q, w, None
    requests = [SlewRequest(s.start_s, s.target, s.max_rate, s.max_accel, where=s.where) for s in sc.slews]
    q, w, plans = apply_slews(t, q, w, requests, [profile(s.target, s.target_q_ib) for s in sc.slews])
    return q, w, {"slews": {"start_s": np.array([p.t_start for p in plans]),
                            "end_s": np.array([p.t_end for p in plans]),
                            "angle_rad": np.array([p.angle for p in plans])}}


def _gnss_spec(sc: Scenario):
    """The receiver model's parameters from the scenario's [gnss] table."""
    from fgnav.gnss.receiver import GnssSpec

    g = sc.gnss
    return GnssSpec(
        rate_hz=g.rate_hz, pseudorange_sigma=g.pseudorange_sigma, pseudorange_rate_sigma=g.pseudorange_rate_sigma,
        antenna_half_cone=g.antenna_half_cone, mask_height=g.mask_height, max_channels=g.max_channels,
        lever_arm_b=np.asarray(g.lever_arm_b), clock_h0=g.clock_h0, clock_h_minus2=g.clock_h_minus2,
        clock_beta=g.clock_beta, clock_bias0=g.clock_bias0, clock_drift0=g.clock_drift0,
    )


def _simulate_gnss(sc, epoch, t_imu, grid_rate, orbit, q_ib, w_ib_b, earth, source, source_name, rng, fault_rngs,
                   fault_rows):
    """Run the receiver model and the pseudorange faults (their rows appended to ``fault_rows``); returns the
    /gnss log (None when not written), the truth clock at the truth times (with the receiver clock jumps) and
    the (min, mean, max) satellites in view."""
    n = len(t_imu)
    if not sc.writes_gnss_pseudoranges:
        return None, np.zeros(n), np.zeros(n), (0.0, 0.0, 0.0)
    from fgnav.gnss.receiver import simulate_gnss

    g = sc.gnss
    spec = _gnss_spec(sc)
    t_epochs = _sample_times(sc.run.duration_s, g.rate_hz, grid_rate)
    keep = ~_in_windows(t_epochs, sc.outage_windows("gnss"))
    out = simulate_gnss(epoch, t_imu, orbit.r_eci, orbit.v_eci, q_ib, t_epochs, spec, source, earth, rng,
                        keep_mask=keep, w_ib_b=w_ib_b)
    out, rows = faults.corrupt_gnss(sc.faults, out, g.pseudorange_sigma, t_imu, orbit.r_eci, fault_rngs)
    fault_rows += rows
    gnss = GnssLog(
        t=out["t"], prn=out["prn"], pseudorange=out["pseudorange"], pseudorange_rate=out["pseudorange_rate"],
        sat_pos_eci=out["sat_pos_eci"], sat_clock=out["sat_clock"],
        spec=runlog.GnssSpec(
            rate_hz=g.rate_hz, pseudorange_sigma=g.pseudorange_sigma, pseudorange_rate_sigma=g.pseudorange_rate_sigma,
            lever_arm_b=np.asarray(g.lever_arm_b, float), clock_q_bias=out["clock_q_bias"],
            clock_q_drift=out["clock_q_drift"], clock_beta=g.clock_beta, ephemeris_source=source_name),
        info={"antenna_half_cone": g.antenna_half_cone, "mask_height": g.mask_height, "max_channels": g.max_channels},
    )
    n_view = out.get("n_visible_per_epoch")
    if n_view is not None and len(n_view):
        stats = (float(np.min(n_view)), float(np.mean(n_view)), float(np.max(n_view)))
    else:
        stats = (0.0, 0.0, 0.0)
    return gnss, faults.with_clock_jumps(sc.faults, t_imu, out["clock_bias"]), out["clock_drift"], stats


def _ephemeris_datasets(source, source_name: str):
    """(broadcast datasets, SP3 datasets, attributes) of the satellite source for /gnss."""
    if source is None:
        return None, None, {}
    ephemeris = precise = None
    if hasattr(source, "to_datasets"):
        datasets = source.to_datasets()
        if source_name.startswith("sp3"):
            precise = datasets
        else:
            ephemeris = datasets
    return ephemeris, precise, {"source": source_name}


def _simulate_observations(sc, epoch, t_truth, orbit, q_ib, w_ib_b, clock_bias, clock_drift, earth, source, rng):
    """The /obs records and the /gnss/products table; returns (ObsLog, products, steered truth clock bias,
    carrier-phase truth tables for /truth or None)."""
    from fgnav.gnss.observables import GAMMA_L1_L2, ObservationSpec, simulate_observations
    from fgnav.gnss.products import SatelliteProducts

    spec = ObservationSpec.from_section(sc.observations.values)
    out = simulate_observations(epoch, t_truth, orbit.r_eci, orbit.v_eci, q_ib, w_ib_b, clock_bias, clock_drift,
                                _gnss_spec(sc), spec, source, earth, rng, outages=sc.outage_windows("gnss"))
    prn = np.asarray(source.prns, dtype=np.int64)
    # c T_GD per satellite (constant over a broadcast record; the median over the rows of each PRN)
    tgd = np.array([np.median(out["group_delay_m"][out["prn"] == k]) if np.any(out["prn"] == k) else 0.0
                    for k in prn])
    zeros = np.zeros((prn.size, 3))
    products = SatelliteProducts(
        prn=prn, pco_l1=zeros, pco_l2=zeros, pco_if=zeros, p1c1_m=out["p1c1_m"][prn - 1],
        p1p2_m=(1.0 - GAMMA_L1_L2) * tgd,
        source=("simulated: zero antenna offsets", "simulated: P1-C1 drawn per PRN",
                "simulated: P1-P2 = (1 - gamma) c T_GD")).to_datasets()
    m = len(out["t"])
    obs = ObsLog(
        t=out["t"], t_tag=out["t_tag"], system=np.full(m, ord("G"), dtype=np.uint8), prn=out["prn"],
        values=out["values"], ssi=out["ssi"], lli=out["lli"],
        spec=runlog.ObsSpec(antenna_offset_b=np.asarray(sc.gnss.lever_arm_b, float), attitude_model="lvlh",
                            time_tags=spec.time_tags, interval_s=spec.interval_s),
        info={"receiver": "fgnav.sim", "signals": ",".join(spec.signals),
              "code_sigma_model": "sigma_zenith / sin(max(elevation, floor))",
              "clock_steps": int(out["clock"].step_t.size),
              **({} if out["phase_truth"] is None else {
                  "phase_sigma_model": "sigma_zenith / sin(max(elevation, floor)) per frequency",
                  "phase_windup": int(spec.phase_windup),
                  "phase_arcs": int(out["phase_truth"]["phase_arcs"]["prn"].size),
                  "cycle_slips": int(out["phase_truth"]["phase_slips"]["t"].size)})})
    return obs, products, out["clock_bias_truth"], out["phase_truth"]


def _imu_calibration_truth(imu) -> dict:
    """The scale/misalignment matrices I + S + M the IMU was simulated with (eq. 9): /truth/imu_calibration
    ``gyro_k`` and ``accel_k`` (3,3); nothing without an IMU."""
    if imu is None:
        return {}
    return {"imu_calibration": {"gyro_k": np.asarray(imu.gyro_matrix, float),
                                "accel_k": np.asarray(imu.accel_matrix, float)}}


def _initial_estimate(sc, orbit, q_ib, clock_bias, clock_drift, rng) -> InitialState:
    """The navigation system's initial estimate: truth at t = 0 plus the scenario's initial errors."""
    e = sc.initial_error
    draw = (lambda sigma, size: rng.normal(0.0, sigma, size)) if e.random else (
        lambda sigma, size: np.full(size, sigma, dtype=float))
    sigma_bg = max(sc.imu.gyro_bias_sigma, 1e-12) if sc.imu.enabled else 1e-12
    sigma_ba = max(sc.imu.accel_bias_sigma, 1e-12) if sc.imu.enabled else 1e-12
    dtheta = draw(e.attitude_sigma, 3)
    # R_true = R_est Exp(dtheta)  =>  q_est = q_true * Exp(-dtheta)
    q_est = att.quat_multiply(q_ib[0], att.quat_from_rotvec(-dtheta))
    return InitialState(
        r_eci=orbit.r_eci[0] + draw(e.position_sigma, 3),
        v_eci=orbit.v_eci[0] + draw(e.velocity_sigma, 3),
        q_ib=att.quat_normalize(q_est),
        gyro_bias=np.zeros(3), accel_bias=np.zeros(3),
        clock_bias=float(clock_bias[0] + draw(e.clock_bias_sigma, 1)[0]),
        clock_drift=float(clock_drift[0] + draw(e.clock_drift_sigma, 1)[0]),
        sigma_r=np.full(3, e.position_sigma), sigma_v=np.full(3, e.velocity_sigma),
        sigma_att=np.full(3, e.attitude_sigma), sigma_gyro_bias=np.full(3, sigma_bg),
        sigma_accel_bias=np.full(3, sigma_ba), sigma_clock_bias=e.clock_bias_sigma,
        sigma_clock_drift=e.clock_drift_sigma,
    )


class _Progress:
    """A tqdm bar over the simulation stages (silent when disabled)."""

    def __init__(self, enabled: bool, stages: list[str]) -> None:
        self._bar = None
        if enabled:
            from tqdm import tqdm

            self._bar = tqdm(total=len(stages), desc="simulate: orbit", unit="stage", leave=False)

    def step(self, name: str) -> None:
        if self._bar is not None:
            self._bar.update(1)
            self._bar.set_description(f"simulate: {name}")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.update(self._bar.total - self._bar.n)
            self._bar.close()


def simulate_to_file(scenario_path: str | os.PathLike, out_path: str | os.PathLike, seed: int | None = None,
                     progress: bool = False) -> tuple[Path, SimulationSummary]:
    """Load the scenario, simulate it and write the run log atomically; returns (path, summary)."""
    sc = load_scenario(scenario_path)
    log, summary = build_runlog(sc, seed=seed, progress=progress)
    path = write_runlog(out_path, log)
    return path, summary
