"""Truncation error of the EGM2008 field and size of the smaller forces along the GRACE-B orbit.

Reads the GRACE-B POD orbit (CSV: D/M/YYYY,HH:MM:SS,X,Y,Z km,VX,VY,VZ dm/s, Earth-fixed, GPS time) and
prints, then writes as JSON:
- the RMS and max of |a_n - a_90| along the orbit (every ``--stride`` th point) for degrees 20, 40, 70;
- the 3-D position difference after 10 s, 60 s and one revolution propagated from the first POD state
  with degree n against degree 90 (8th-order Runge-Kutta, 60 s steps);
- the same for Sun + Moon (degree 90 with and without) and solid Earth tides (over one revolution and
  over the whole arc);
- the drift of a degree-90 + Sun + Moon + tides propagation from the first POD state against the POD
  orbit over one revolution (radial / along / cross RMS and max).

    python tools/gravity_truncation.py [--csv FILE] [--arc-hours 12] [-o out.json]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
from pathlib import Path

import numpy as np

from fgnav import frames
from fgnav.orbitdet.forces import OrbitForceModel
from fgnav.orbitdet.propagate import propagate_arc

DEFAULT_CSV = (Path(__file__).resolve().parents[1].parent / "shared" / "data" / "leo" / "grace_b_2010-07-27"
               / "grcb_truth_0000_1200.csv")
REVOLUTION_S = 5640.0  # GRACE-B at ~455 km: 94 min


def read_pod_csv(path: Path) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """(epoch_gps_s of the first row, t (N,) s since it, r_itrf (N,3) m, v_itrf (N,3) m/s)."""
    rows = np.loadtxt(path, delimiter=",", dtype=str)
    origin = dt.datetime(1980, 1, 6)
    gps_s = np.array([int((dt.datetime.strptime(f"{d} {h}", "%d/%m/%Y %H:%M:%S") - origin).total_seconds())
                      for d, h in rows[:, :2]])
    values = rows[:, 2:].astype(float)
    return int(gps_s[0]), (gps_s - gps_s[0]).astype(float), values[:, :3] * 1e3, values[:, 3:] * 0.1


def _position_gap(model_a, model_b, x0, times) -> list[float]:
    """3-D distance (m) between the two models' propagations from x0 at each of ``times``."""
    grid = np.unique(np.concatenate(([0.0], np.asarray(times, dtype=float),
                                     np.arange(60.0, max(times), 60.0))))
    arc_a = propagate_arc(model_a, grid, x0)
    arc_b = propagate_arc(model_b, grid, x0)
    idx = np.searchsorted(grid, times)
    return [float(np.linalg.norm(arc_a[i, :3] - arc_b[i, :3])) for i in idx]


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--csv", type=Path, default=DEFAULT_CSV)
    parser.add_argument("--arc-hours", type=float, default=12.0, help="arc for the tide effect (h)")
    parser.add_argument("--stride", type=int, default=6, help="every n-th POD point for the accelerations")
    parser.add_argument("-o", "--output", type=Path, default=Path("gravity_truncation.json"))
    args = parser.parse_args(argv)

    epoch, t, r_itrf, v_itrf = read_pod_csv(args.csv)
    earth = frames.EarthOrientation(epoch, 0.0, float(t[-1]))
    r_eci, v_eci = earth.itrf_to_j2000(t, r_itrf, v_itrf)
    x0 = np.hstack((r_eci[0], v_eci[0]))
    span = (0.0, float(t[-1]))
    arc_s = min(args.arc_hours * 3600.0, float(t[-1]))

    def model(degree, sun_moon=False, tides=False):
        return OrbitForceModel(epoch, span, degree=degree, sun_moon=sun_moon, solid_tides=tides)

    full = model(90)
    sel = slice(None, None, args.stride)
    a90 = full.accel(t[sel], r_eci[sel])
    out = {"csv": args.csv.name, "epoch_gps_s": epoch, "points": int(a90.shape[0]), "truncation": {}}
    horizons = [10.0, 60.0, REVOLUTION_S]
    for degree in (20, 40, 70):
        m = model(degree)
        diff = np.linalg.norm(m.accel(t[sel], r_eci[sel]) - a90, axis=1)
        gaps = _position_gap(m, full, x0, horizons)
        out["truncation"][degree] = {"accel_rms_m_s2": float(np.sqrt(np.mean(diff**2))),
                                     "accel_max_m_s2": float(diff.max()),
                                     "position_after_10s_m": gaps[0], "position_after_60s_m": gaps[1],
                                     "position_after_one_rev_m": gaps[2]}
    with_bodies = model(90, sun_moon=True)
    bodies = np.linalg.norm(with_bodies.third_body_accel(t[sel], r_eci[sel]), axis=1)
    with_tides = model(90, tides=True)
    tides = np.linalg.norm(with_tides.tide_accel(t[sel], r_eci[sel]), axis=1)
    out["sun_moon"] = {"accel_rms_m_s2": float(np.sqrt(np.mean(bodies**2))), "accel_max_m_s2": float(bodies.max()),
                       "position_after_one_rev_m": _position_gap(with_bodies, full, x0, [REVOLUTION_S])[0]}
    tide_gaps = _position_gap(with_tides, full, x0, [REVOLUTION_S, arc_s])
    out["solid_tides"] = {"accel_rms_m_s2": float(np.sqrt(np.mean(tides**2))), "accel_max_m_s2": float(tides.max()),
                          "position_after_one_rev_m": tide_gaps[0], "position_after_arc_m": tide_gaps[1],
                          "arc_s": arc_s}

    # The whole model against the POD orbit, from the first POD state.
    rev = t <= REVOLUTION_S
    best = model(90, sun_moon=True, tides=True)
    arc = propagate_arc(best, t[rev], x0)
    ric = frames.rot_j2000_to_ric(r_eci[rev], v_eci[rev])
    err = np.einsum("nij,nj->ni", ric, arc[:, :3] - r_eci[rev])
    out["pod_drift_one_rev"] = {"model": "EGM2008 90x90, Sun, Moon, solid tides, no drag",
                                "rms_ric_m": np.sqrt(np.mean(err**2, axis=0)).tolist(),
                                "max_ric_m": np.abs(err).max(axis=0).tolist(),
                                "max_3d_m": float(np.linalg.norm(err, axis=1).max())}

    for degree, row in out["truncation"].items():
        print(f"degree {degree:2d} vs 90: accel RMS {row['accel_rms_m_s2']:.2e} max {row['accel_max_m_s2']:.2e} m/s^2;"
              f" position after 10 s {row['position_after_10s_m']:.2e} m, 60 s {row['position_after_60s_m']:.2e} m,"
              f" one rev {row['position_after_one_rev_m']:.3f} m")
    for name in ("sun_moon", "solid_tides"):
        row = out[name]
        extra = f", {row['arc_s'] / 3600:.0f} h {row['position_after_arc_m']:.3f} m" if name == "solid_tides" else ""
        print(f"{name}: accel RMS {row['accel_rms_m_s2']:.2e} max {row['accel_max_m_s2']:.2e} m/s^2; "
              f"position after one rev {row['position_after_one_rev_m']:.3f} m{extra}")
    d = out["pod_drift_one_rev"]
    print(f"POD drift over one revolution ({d['model']}): RIC RMS {np.round(d['rms_ric_m'], 3).tolist()} m, "
          f"max {np.round(d['max_ric_m'], 3).tolist()} m, 3-D max {d['max_3d_m']:.3f} m")
    args.output.write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
