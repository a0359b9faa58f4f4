"""Detection scoring (fgnav.evaluate.detections) and the report's fault section on hand-made monitors."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from fgnav.estimate import MeasKind, MeasStatus
from fgnav.evaluate.detections import detection_summary
from fgnav.evaluate.fault_report import fault_sections

U, G, D = int(MeasStatus.USED), int(MeasStatus.GATED), int(MeasStatus.DOWNWEIGHTED)
PR, ST = int(MeasKind.PSEUDORANGE), int(MeasKind.STAR)


def _log(fault_t, fault_prn, fault_kind, fault_err, jumps=()):
    extra = {"fault_rows": {"t": np.asarray(fault_t, float), "prn": np.asarray(fault_prn, int),
                            "kind": np.asarray(fault_kind, int), "fault": np.zeros(len(fault_t), int),
                            "error": np.asarray(fault_err, float)},
             "fault_windows": {"fault": np.array([0]), "type": np.array([0]), "start_s": np.array([10.0]),
                               "end_s": np.array([12.0]), "prn": np.array([5])}}
    if jumps:
        extra["clock_jumps"] = {"t": np.asarray(jumps, float), "size_m": np.full(len(jumps), 299792.458)}
    return SimpleNamespace(
        truth=SimpleNamespace(extra=extra), attrs={"scenario": "[[fault]]\ntype = 'pseudorange_outlier'\n"},
        gnss=SimpleNamespace(spec=SimpleNamespace(pseudorange_sigma=15.0, pseudorange_rate_sigma=0.2)),
        star=SimpleNamespace(spec=SimpleNamespace(sigma_cross=1e-4)))


def _est(t, prn, kind, status, weight=None, attrs=None):
    mon = {"meas_t": np.asarray(t, float), "meas_prn": np.asarray(prn, int), "meas_kind": np.asarray(kind, int),
           "meas_status": np.asarray(status, int),
           "meas_weight": np.ones(len(t)) if weight is None else np.asarray(weight, float)}
    return SimpleNamespace(monitor=mon, attrs=attrs or {}, method="ekf-robust")


def test_counts_true_missed_false_per_kind():
    # faults: PRN 5 at t = 10, 11, 12 (150 m, 150 m, 30 m = 2 sigma), one star frame at t = 11 (5 deg)
    log = _log([10, 11, 12, 11], [5, 5, 5, 0], [PR, PR, PR, ST], [150.0, 150.0, 30.0, 0.087])
    t = [10, 10, 11, 11, 12, 12, 13, 13, 11, 12]
    prn = [5, 6, 5, 6, 5, 6, 5, 6, 0, 0]
    kind = [PR] * 8 + [ST, ST]
    status = [G, U, U, U, U, D, U, U, G, U]  # found 10, missed 11 (significant), missed 12 (small), false 12/6
    weight = [0, 1, 1, 1, 1, 0.05, 1, 1, 0, 1]
    d = detection_summary(log, _est(t, prn, kind, status, weight))
    pr = d["pseudorange"]
    assert (pr["n_faulty"], pr["n_faulty_significant"], pr["true"], pr["missed"], pr["missed_significant"],
            pr["false"]) == (3, 2, 1, 2, 1, 1)
    assert pr["false_epoch_fraction"] == 0.25  # one epoch (12) of 4 has a false exclusion
    assert d["star"]["true"] == 1 and d["star"]["false"] == 0 and d["star"]["missed"] == 0


def test_a_small_robust_weight_counts_as_not_used_and_a_large_one_as_used():
    log = _log([10], [5], [PR], [150.0])
    d = detection_summary(log, _est([10, 10], [5, 6], [PR, PR], [U, U], [0.05, 0.5]))
    # status USED with weight 0.05 is not a "not used" status: the estimator marks it DOWNWEIGHTED itself;
    # here it is used with a weight under the reject weight, so it is neither found nor missed
    assert d["pseudorange"]["missed"] == 0 and d["pseudorange"]["true"] == 0


def test_clock_jumps_matched_within_the_window():
    log = _log([], [], [], [], jumps=(100.0, 500.0))
    est = _est([1], [3], [PR], [U], attrs={"clock_jump_t": np.array([100.0, 900.0])})
    assert detection_summary(log, est)["clock_jumps"] == {"n_true": 2, "found": 1, "missed": 1, "false": 1}


def test_report_section_lists_the_scenario_faults_and_the_table():
    log = _log([10], [5], [PR], [150.0])
    est = _est([10, 11], [5, 5], [PR, PR], [G, U])
    res = SimpleNamespace(method="ekf-robust", monitor=est.monitor)
    parts = fault_sections(log, [res], {"ekf-robust": {"detections": detection_summary(log, est)}})
    text = "".join(parts)
    assert "Faults and detections" in text and "pseudorange_outlier" in text and "<img" in text
    assert "<td>pseudorange</td><td>2</td><td>1 (1)</td><td>1</td>" in text
