"""Error budget: one-at-a-time runs with each error source alone, all sources together, and none.

A source is switched off by scaling its scenario sigmas by :data:`OFF_FACTOR` (1e-9, not 0: every random
draw still happens, so the simulator's streams, and with them the realisation of every other source, stay
those of the nominal run) or, for the force model, by simulating with the estimators' own J2 field and no
third body, radiation pressure or drag. The estimators always see the nominal scenario's sensor
specifications and initial sigmas (:func:`with_nominal_knowledge`): only the errors change, not what the
navigation system believes about them. Faults ([[fault]] tables) are not an error source of the budget and
are left out of every case.

For an estimator that is linear in its errors, e_all - e_none = sum_s (e_s - e_none) for the runs of one
realisation (``none``, every source off, is the floor the estimator reaches without any error: linearisation
and model residue, contained in every run), and the mean squares add, up to cross terms that average to zero
over runs: RMS_all^2 = sum_s (RMS_s^2 - RMS_none^2) + RMS_none^2.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fgnav.campaign.dispersions import section_of

#: Scale of a switched-off source's sigmas.
OFF_FACTOR = 1e-9
#: Error source -> the (section, key) sigmas it scales ("gravity_model" switches the truth force model instead).
SOURCES: dict[str, tuple[tuple[str, str], ...]] = {
    "gyro_bias": (("imu", "gyro_bias_sigma_deg_per_h"),),
    "gyro_noise": (("imu", "gyro_noise_sigma_deg_per_h"), ("imu", "gyro_resolution_deg_per_h")),
    "accel_bias": (("imu", "accel_bias_sigma_ug"),),
    "accel_noise": (("imu", "accel_noise_sigma_ug"), ("imu", "accel_resolution_ug")),
    "pseudorange_noise": (("gnss", "pseudorange_sigma_m"), ("gnss", "pseudorange_rate_sigma_mps")),
    "clock": (("gnss", "clock_h0"), ("gnss", "clock_h_minus2")),
    "star_noise": (("star_tracker", "noise_cross_arcsec"), ("star_tracker", "noise_roll_arcsec")),
    "imu_calibration": (("imu", "gyro_scale_sigma_ppm"), ("imu", "gyro_misalignment_sigma_arcsec"),
                        ("imu", "accel_scale_sigma_ppm"), ("imu", "accel_misalignment_sigma_arcsec")),
    "gravity_model": (),
    "initial_error": (("initial_error", "position_sigma_m"), ("initial_error", "velocity_sigma_mps"),
                      ("initial_error", "attitude_sigma_deg"), ("initial_error", "clock_bias_sigma_m"),
                      ("initial_error", "clock_drift_sigma_mps")),
}
#: Budget cases: every source alone, then all together and none.
CASES = (*SOURCES, "all", "none")
#: The force model of a run without force-model error: the estimators' own field (fgnav.gravity J2).
_EXACT_FORCES = {"gravity": "j2", "third_body": False, "srp_cr_area_over_mass_m2_per_kg": 0.0, "drag": False}


def _value(tables: dict, section: str, key: str):
    from fgnav.config import _SCHEMA

    return section_of(tables, section).get(key, _SCHEMA[section][key].default)


def switch_off(tables: dict, source: str) -> None:
    """Switch ``source`` off in the parsed scenario ``tables`` (in place)."""
    if source == "gravity_model":
        section_of(tables, "orbit").update(_EXACT_FORCES)
        return
    for section, key in SOURCES[source]:
        value = _value(tables, section, key)
        if value is not None:
            section_of(tables, section)[key] = float(value) * OFF_FACTOR


def case_tables(tables: dict, case: str) -> dict:
    """The scenario tables of budget ``case`` (a source alone, ``all`` or ``none``) from a run's tables."""
    import copy

    if case not in CASES:
        raise ValueError(f"unknown budget case {case!r}; valid: {', '.join(CASES)}")
    out = copy.deepcopy(tables)
    out.pop("fault", None)
    for source in SOURCES:
        if case == "none" or (case != "all" and source != case):
            switch_off(out, source)
    return out


def with_nominal_knowledge(log, nominal) -> None:
    """Give the run log ``log`` (in place) the sensor specifications and initial sigmas of the run log
    ``nominal``: what the estimators believe stays that of the nominal scenario."""
    for group in ("imu", "gnss", "star"):
        mine, theirs = getattr(log, group), getattr(nominal, group)
        if mine is not None and theirs is not None:
            mine.spec = theirs.spec
    if log.star is not None and nominal.star is not None and log.star.cov is not None:
        log.star.cov = nominal.star.cov
    sigmas = {f.name: getattr(nominal.initial, f.name) for f in dataclasses.fields(nominal.initial)
              if f.name.startswith("sigma_")}
    log.initial = dataclasses.replace(log.initial, **sigmas)


def budget_table(pooled: dict[str, dict[str, float]]) -> dict:
    """Per figure (``pos_m``, ``vel_mps``, ``att_rad``): each case's RMS, each source's share of the
    all-sources mean square, and the check of the sum of squares against the all-sources run.

    ``pooled``: {case: {figure: RMS over runs}} (sqrt of the mean over runs of the mean square). Every
    single-source run holds the floor of the ``none`` run as well, so a source's contribution is
    RMS_s^2 - RMS_none^2, and the check is (sum_s (RMS_s^2 - RMS_none^2) + RMS_none^2) / RMS_all^2 (1 when the
    sources add up)."""
    out: dict = {}
    figures = sorted({f for v in pooled.values() for f in v})
    for fig in figures:
        rms = {c: pooled[c].get(fig) for c in CASES if c in pooled}
        all_ms = (rms.get("all") or 0.0) ** 2
        floor_ms = (rms.get("none") or 0.0) ** 2
        contrib = {s: rms[s] ** 2 - floor_ms for s in SOURCES if rms.get(s) is not None}
        total = float(sum(contrib.values()) + floor_ms)
        out[fig] = {
            "rms": rms,
            "contribution_rms": {s: float(np.sqrt(max(v, 0.0))) for s, v in contrib.items()},
            "share_of_all": {s: (v / all_ms if all_ms > 0 else None) for s, v in contrib.items()},
            "sum_of_squares_rms": float(np.sqrt(max(total, 0.0))),
            "all_rms": rms.get("all"),
            "none_rms": rms.get("none"),
            "sum_over_all": float(total / all_ms) if all_ms > 0 else None,
        }
    return out
