"""Iono-free P1/P2 code of GRACE-B (2010-07-27) against the POD truth: residual std by elevation, per PRN.

Reads the shared GRACE-B files (GRCB2080.10D Hatanaka RINEX 2.20, grcb_truth_0000_1200.csv, COD15942.EPH)
and the IGS05 ANTEX and CODE DCB products, and computes, for each observation,

    res = P_IF - (|r_apc(t_rx - tau) - r_ant(t_rx)| + d_shapiro - c (dt_sat - 2 r.v/c^2))

with the precise code model of fgnav (:func:`fgnav.gnss.code_model.precise_transmit_states`), r_ant the
truth centre of mass plus the receiver antenna offset rotated by GRACE-B's nominal attitude
(``fgnav.attitude.orbit_frame_attitude("nominal-leading")``: body x = -along-track, z = nadir), then
removes one clock per epoch (the epoch mean; PRN 32's biased pass 10:25-11:00 left out) and prints the std
overall, below 10 deg and above 60 deg of elevation, and the mean residual per PRN. With
``--scan`` it repeats for antenna offsets 0.3-0.7 m along body -z.

    python tools/check_grace_code.py [--every 6] [--offset 0.5] [--scan] [--no-pco] [--c1]
"""

from __future__ import annotations

import argparse
import datetime as _dt
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgnav.attitude import orbit_frame_attitude
from fgnav.frames import EarthOrientation
from fgnav.gnss.antex import read_antex
from fgnav.gnss.code_model import elevation, precise_transmit_states
from fgnav.gnss.corrections import iono_free
from fgnav.gnss.dcb import read_dcb
from fgnav.gnss.geometry import predict_pseudorange
from fgnav.gnss.products import SatelliteProducts
from fgnav.gnss.rinex_obs import read_rinex_obs
from fgnav.gnss.sp3 import read_sp3

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
GRACE = DATA / "leo" / "grace_b_2010-07-27"
PRODUCTS = DATA / "gnss" / "products"
_GPS_ORIGIN = _dt.datetime(1980, 1, 6)
#: 2010-07-27 00:00:00 GPS time.
EPOCH_GPS_S = int((_dt.datetime(2010, 7, 27) - _GPS_ORIGIN).total_seconds())
#: The PRN 32 pass 10:25-11:00 with a +15 m code bias (s since EPOCH_GPS_S).
BIASED_ARC = (32, 10 * 3600.0 + 25 * 60.0, 11 * 3600.0)


@dataclass
class CodeObservations:
    """GPS code observations of a RINEX 2 file: ``t`` (M,) s since ``epoch_gps_s``, ``prn`` (M,), ``values``
    code -> (M,) m (NaN where absent)."""

    epoch_gps_s: int
    t: np.ndarray
    prn: np.ndarray
    values: dict[str, np.ndarray]


def read_code(path: Path, codes: tuple[str, ...] = ("C1", "P1", "P2")) -> CodeObservations:
    """The GPS code columns of a RINEX observation file (:func:`fgnav.gnss.rinex_obs.read_rinex_obs`), with
    times since EPOCH_GPS_S (the epochs of GRCB2080.10D are GPS time)."""
    rinex = read_rinex_obs(path)
    gps = rinex.system == ord("G")
    t = rinex.t_tag[gps] + float(rinex.epoch_gps_s - EPOCH_GPS_S)
    return CodeObservations(EPOCH_GPS_S, t, rinex.prn[gps].astype(np.int64),
                            {c: rinex.values[c][gps] for c in codes})


def read_truth_csv(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The LEOGPS truth CSV (D/M/YYYY,HH:MM:SS, km, dm/s, Earth-fixed, GPS time): t (s since
    EPOCH_GPS_S), r_ecef (N,3) m, v_ecef (N,3) m/s."""
    t, states = [], []
    for line in path.read_text().splitlines():
        date, clock, *numbers = line.split(",")
        day, month, year = (int(v) for v in date.split("/"))
        hour, minute, second = clock.split(":")
        stamp = _dt.datetime(year, month, day, int(hour), int(minute))
        t.append((stamp - _GPS_ORIGIN).total_seconds() - EPOCH_GPS_S + float(second))
        states.append([float(v) for v in numbers])
    s = np.array(states)
    return np.array(t), s[:, :3] * 1e3, s[:, 3:] * 0.1


@dataclass
class Residuals:
    """Per-observation residuals after one clock per epoch: ``t``, ``prn``, ``res_m``, ``elev_deg``."""

    t: np.ndarray
    prn: np.ndarray
    res_m: np.ndarray
    elev_deg: np.ndarray


def code_residuals(obs: CodeObservations, truth_t: np.ndarray, r_eci: np.ndarray, v_eci: np.ndarray,
                   earth: EarthOrientation, sp3, products: SatelliteProducts | None,
                   antenna_offset_b: np.ndarray, use_c1: bool = False, min_sats: int = 4,
                   excluded_arcs: tuple[tuple[int, float, float], ...] = ()) -> Residuals:
    """Iono-free code residuals (P1/P2, or C1 + P1-C1 bias with P2) at the truth epochs, epoch clock removed.

    ``excluded_arcs``: (prn, t_start, t_end) passes left out before the clock is estimated.
    """
    index = np.searchsorted(truth_t, obs.t)
    index = np.clip(index, 0, truth_t.size - 1)
    on_truth = np.abs(truth_t[index] - obs.t) < 1e-6
    p1 = obs.values["P1"]
    if use_c1:
        p1 = obs.values["C1"] + products.p1c1_for(obs.prn)
    code_if = iono_free(p1, obs.values["P2"])
    keep = on_truth & np.isfinite(code_if)
    for arc_prn, t0, t1 in excluded_arcs:
        keep &= ~((obs.prn == arc_prn) & (obs.t >= t0) & (obs.t <= t1))
    t, prn, code_if, index = obs.t[keep], obs.prn[keep], code_if[keep], index[keep]
    r_com, v_com = r_eci[index], v_eci[index]
    r_ant = r_com + np.einsum("nij,j->ni", orbit_frame_attitude("nominal-leading", r_com, v_com), antenna_offset_b)
    sats = precise_transmit_states(sp3, earth, obs.epoch_gps_s, t, prn, r_ant, products)
    rho, _, los = predict_pseudorange(r_ant, v_com, 0.0, 0.0, sats)
    res = code_if - rho
    elev = np.degrees(elevation(r_ant, los))
    ok = np.isfinite(res)
    t, prn, res, elev = t[ok], prn[ok], res[ok], elev[ok]
    epochs, inverse, counts = np.unique(t, return_inverse=True, return_counts=True)
    clock = np.bincount(inverse, weights=res) / counts
    enough = counts[inverse] >= min_sats
    return Residuals(t[enough], prn[enough], (res - clock[inverse])[enough], elev[enough])


def load_case(every: int = 1, use_products: bool = True):
    """The GRACE-B observations (every ``every``-th epoch), truth in J2000, Earth orientation, SP3, products."""
    obs = read_code(GRACE / "GRCB2080.10D")
    truth_t, r_ecef, v_ecef = read_truth_csv(GRACE / "grcb_truth_0000_1200.csv")
    earth = EarthOrientation(EPOCH_GPS_S, truth_t[0] - 120.0, truth_t[-1] + 120.0)
    r_eci, v_eci = earth.itrf_to_j2000(truth_t, r_ecef, v_ecef)
    epoch_rows = np.isin(obs.t, truth_t[::every])
    obs = CodeObservations(obs.epoch_gps_s, obs.t[epoch_rows], obs.prn[epoch_rows],
                           {k: v[epoch_rows] for k, v in obs.values.items()})
    sp3 = read_sp3(GRACE / "COD15942.EPH")
    products = None
    if use_products:
        products = SatelliteProducts.build(
            np.unique(obs.prn), EPOCH_GPS_S, read_antex(PRODUCTS / "igs05.atx.gz"),
            read_dcb(PRODUCTS / "P1C1_2010-07.DCB"), read_dcb(PRODUCTS / "P1P2_2010-07.DCB"))
    return obs, truth_t, r_eci, v_eci, earth, sp3, products


def summary(res: Residuals) -> dict:
    """Std overall and by elevation band, per-PRN mean and count."""
    low, high = res.elev_deg < 10.0, res.elev_deg > 60.0
    prns = np.unique(res.prn)
    return {
        "n": res.res_m.size,
        "std": float(np.std(res.res_m)),
        "std_below_10": float(np.std(res.res_m[low])),
        "std_above_60": float(np.std(res.res_m[high])),
        "prn_mean": {int(p): float(np.mean(res.res_m[res.prn == p])) for p in prns},
        "prn_count": {int(p): int(np.sum(res.prn == p)) for p in prns},
    }


def _print_summary(title: str, s: dict) -> None:
    means = np.array(list(s["prn_mean"].values()))
    print(f"{title}: {s['n']} residuals, std {s['std']:.3f} m; below 10 deg {s['std_below_10']:.3f} m; "
          f"above 60 deg {s['std_above_60']:.3f} m; per-PRN means {means.min():+.3f} .. {means.max():+.3f} m")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--every", type=int, default=1, help="use every n-th epoch (default all)")
    parser.add_argument("--offset", type=float, default=0.5, help="antenna offset along body -z (m)")
    parser.add_argument("--scan", action="store_true", help="scan the antenna offset 0.3-0.7 m along -z")
    parser.add_argument("--no-pco", action="store_true", help="leave out the satellite antenna offsets")
    parser.add_argument("--c1", action="store_true", help="C1 + P1-C1 bias in place of P1")
    parser.add_argument("--keep-biased-arc", action="store_true",
                        help="keep the PRN 32 pass 10:25-11:00 (+15 m code bias) in the statistics")
    args = parser.parse_args()
    obs, truth_t, r_eci, v_eci, earth, sp3, products = load_case(args.every)
    if args.no_pco:
        products = SatelliteProducts(products.prn, 0 * products.pco_l1, 0 * products.pco_l2, 0 * products.pco_if,
                                     products.p1c1_m, products.p1p2_m, ("ANTEX none",) + products.source[1:])
    offsets = np.arange(0.3, 0.701, 0.05) if args.scan else [args.offset]
    for d in offsets:
        res = code_residuals(obs, truth_t, r_eci, v_eci, earth, sp3, products, np.array([0.0, 0.0, -d]),
                             use_c1=args.c1, excluded_arcs=() if args.keep_biased_arc else (BIASED_ARC,))
        s = summary(res)
        _print_summary(f"antenna offset {d:.2f} m along -z", s)
        if not args.scan:
            for p, m in s["prn_mean"].items():
                print(f"  G{p:02d}: mean {m:+.3f} m ({s['prn_count'][p]} obs)")
            if args.keep_biased_arc:
                arc = (res.prn == BIASED_ARC[0]) & (res.t >= BIASED_ARC[1]) & (res.t <= BIASED_ARC[2])
                print(f"  G32 10:25-11:00 pass: mean {np.mean(res.res_m[arc]):+.2f} m ({arc.sum()} obs)")


if __name__ == "__main__":
    main()
