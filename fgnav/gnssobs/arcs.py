"""Carrier-phase arcs: each GPS satellite's dual-frequency phase split where its ambiguity may have changed.

An arc is a run of one satellite's rows over which both carrier ambiguities N1, N2 are constant, so that one
float ambiguity per arc suffices. A row starts a new arc when, in this order of precedence:

1. ``lli``: bit 0 of the loss-of-lock indicator is set on L1 or L2 (the receiver's own word);
2. ``gap``: the satellite's previous usable row is more than ``max_gap_s`` earlier;
3. ``gf``: the geometry-free phase GF = lambda1 L1 - lambda2 L2 (m) jumps. GF holds only the ionosphere
   (-(1 - f1^2/f2^2) I1), the ambiguities and noise; a slip (dN1, dN2) moves it by lambda1 dN1 - lambda2 dN2
   (19.0 cm for (1, 0), -24.4 cm for (0, 1), -5.4 cm for (1, 1), 0.3 cm for (9, 7), 0 for (77, 60)). Each
   epoch is predicted by a polynomial of degree ``gf_degree`` fitted (least squares, in time) to the previous
   ``gf_window`` rows of the arc, and the row breaks when |GF - prediction| exceeds
   max(``gf_threshold_m``, ``gf_sigma_factor`` x the RMS of the arc's previous ``gf_scatter_epochs``
   prediction residuals) and the next row, predicted from the same fit, stays beyond the threshold on the
   same side (a step, not a spike).
4. ``mw``: the Melbourne-Wuebbena combination jumps. MW = (f1 Phi1 - f2 Phi2)/(f1 - f2) - (f1 P1 + f2 P2)/
   (f1 + f2) (Phi in m) = lambda_WL N_WL + noise with lambda_WL = c/(f1 - f2) = 0.862 m and N_WL = N1 - N2: free
   of geometry, clocks and (first-order) ionosphere, so a slip moves it by dN1 - dN2 wide-lane cycles. Each row
   is compared with the mean of the arc's previous rows; it breaks when the deviation exceeds
   max(``mw_threshold_cycles``, ``mw_sigma_factor`` x the scatter of those rows x sqrt(1 + 1/n)) and the next
   row confirms it (same side, beyond the threshold, within the threshold of this row).

The last row of an arc breaks on its own test alone (no next row to confirm it). GF is blind where
lambda1 dN1 = lambda2 dN2 (77:60, and 9:7 to 3 mm); MW is blind to dN1 = dN2 (GF sees those, 5.4 cm per
cycle): together they leave only slips that are small in both, such as (5, 4) (2.5 cm GF, one wide-lane cycle),
which MW finds when its scatter is well under a third of a cycle.

Noise figures behind the defaults. MW scatter is the code's: sigma_MW = sigma_P sqrt(f1^2 + f2^2)/(f1 + f2)
= 0.71 sigma_P for equal P1 and P2 noise (0.25 cycles for 0.3 m code); GRACE-B's BlackJack gives 0.12 cycles
(median per arc, 90 % of arcs below 0.19). A floor of 0.6 cycles with 4 sigma and the confirming row keeps
false breaks near none and finds every slip of two wide-lane cycles and more, and one cycle where the scatter
is GRACE-B's. GF: white phase noise of 2-3 mm per frequency gives 3-4 mm of GF and about 5 mm of one-step
prediction residual (linear fit to 4 rows), so a 3 cm floor finds every slip with |lambda1 dN1 - lambda2 dN2| >=
4 cm in quiet data. A low LEO moves 75 km through the ionosphere in 10 s: on GRACE-B the one-step residual
has 1.3 cm RMS, 2 % of rows above 3 cm and long stretches at several centimetres, which a fixed 3 cm
threshold would break thousands of times. The floating part (6 x the recent residual RMS over 20 rows) follows
that scatter; the price is that small GF-only slips inside a disturbed stretch go unseen there.

Arcs shorter than ``min_arc_epochs`` rows are unusable (arc = -1), as are non-GPS rows and rows without L1,
L2, P2 or a band-1 code (P1 else C1). Signals: RINEX 2 ``L1``/``L2``/``P1``/``C1``/``P2``, RINEX 3 the first
of ``L1C``/``L1W``, ``L2W``/``L2P``/``L2C``, ``C1W``/``C1P`` then ``C1C``, ``C2W``/``C2P``, filled row-wise.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from fgnav.errors import FgnavInputError
from fgnav.gnss.corrections import F_L1, F_L2, LAMBDA_L1, LAMBDA_L2
from fgnav.gnssobs.code import CA_CODES, P1_CODES, P2_CODES
from fgnav.runlog import ObsLog

L1_CODES = ("L1", "L1C", "L1W")
L2_CODES = ("L2", "L2W", "L2P", "L2C")
LAMBDA_WL = LAMBDA_L1 * F_L1 / (F_L1 - F_L2)  # c / (f1 - f2) = 0.862 m
REASONS = ("first", "lli", "gap", "gf", "mw")
BREAK_REASONS = REASONS[1:]


@dataclass(frozen=True)
class ArcOptions:
    """Arc segmentation and cycle-slip tests (section ``[arcs]``; module docstring for the reasoning).

    max_gap_s: a satellite's rows more than this apart (s) start a new arc (15 s: any missing 10 s epoch).
    gf_threshold_m: floor of the geometry-free jump test (m of lambda1 L1 - lambda2 L2).
    gf_sigma_factor: ... or this many times the RMS of the arc's last ``gf_scatter_epochs`` residuals.
    gf_window: rows of the arc fitted to predict the next GF; gf_degree: the fit's polynomial degree.
    gf_scatter_epochs: rows of the running GF residual RMS.
    mw_threshold_cycles: floor of the Melbourne-Wuebbena test (wide-lane cycles, 0.862 m each).
    mw_sigma_factor: ... or this many times the scatter of the arc's MW so far, whichever is larger.
    min_arc_epochs: arcs with fewer rows are unusable (arc = -1).
    use_lli: break at the receiver's loss-of-lock flags."""

    max_gap_s: float = 15.0
    gf_threshold_m: float = 0.03
    gf_sigma_factor: float = 6.0
    gf_window: int = 4
    gf_degree: int = 1
    gf_scatter_epochs: int = 20
    mw_threshold_cycles: float = 0.6
    mw_sigma_factor: float = 4.0
    min_arc_epochs: int = 10
    use_lli: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "use_lli":
                if not isinstance(value, bool):
                    raise FgnavInputError(f"[arcs] use_lli = {value!r}: expected true or false")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
                raise FgnavInputError(f"[arcs] {f.name} = {value!r}: expected a finite number")
            if f.type == "int" and int(value) != value:
                raise FgnavInputError(f"[arcs] {f.name} = {value!r}: expected a whole number")
        positive = ("max_gap_s", "gf_threshold_m", "mw_threshold_cycles", "gf_window", "gf_scatter_epochs",
                    "min_arc_epochs")
        for name in positive:
            if getattr(self, name) <= 0:
                raise FgnavInputError(f"[arcs] {name} = {getattr(self, name)!r}: expected > 0")
        for name in ("gf_sigma_factor", "mw_sigma_factor", "gf_degree"):
            if getattr(self, name) < 0:
                raise FgnavInputError(f"[arcs] {name} = {getattr(self, name)!r}: expected >= 0")
        if self.gf_degree >= self.gf_window:
            raise FgnavInputError(f"[arcs] gf_degree = {self.gf_degree!r}: expected below gf_window = "
                                  f"{self.gf_window} (a fit needs more rows than coefficients)")


@dataclass(frozen=True)
class ArcSegmentation:
    """Arcs of one ``/obs``: ``arc`` (M) id per row, -1 where unusable; arcs numbered by PRN then start time.

    arc_prn, arc_start_reason (n_arcs): PRN and why each arc starts (``first``, ``lli``, ``gap``, ``gf``,
    ``mw``; the first of these when several fire). slip_t, slip_prn, slip_reason: every break found (not
    ``first``), also those that start an arc too short to use. gf_m (M) geometry-free phase (m), mw_cycles (M)
    Melbourne-Wuebbena (wide-lane cycles), NaN where a signal is absent."""

    arc: np.ndarray
    n_arcs: int
    arc_prn: np.ndarray
    arc_start_reason: np.ndarray
    slip_t: np.ndarray
    slip_prn: np.ndarray
    slip_reason: np.ndarray
    gf_m: np.ndarray
    mw_cycles: np.ndarray

    def counts(self) -> dict[str, int]:
        """Breaks by reason (``lli``, ``gap``, ``gf``, ``mw``)."""
        return {r: int(np.count_nonzero(self.slip_reason == r)) for r in BREAK_REASONS}


def _signal(obs: ObsLog, codes: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The first of ``codes`` present, filled row-wise from the next ones where NaN; and its LLI bit 0."""
    values = np.full(len(obs), np.nan)
    lost = np.zeros(len(obs), bool)
    for code in codes:
        if code in obs.values:
            fill = ~np.isfinite(values)
            values[fill] = obs.values[code][fill]
            if code in obs.lli:
                lost[fill] = (obs.lli[code][fill] & 1) != 0
    return values, lost


def geometry_free_m(l1_cycles: np.ndarray, l2_cycles: np.ndarray) -> np.ndarray:
    """GF = lambda1 L1 - lambda2 L2 (m)."""
    return LAMBDA_L1 * np.asarray(l1_cycles, float) - LAMBDA_L2 * np.asarray(l2_cycles, float)


def melbourne_wuebbena_cycles(l1_cycles: np.ndarray, l2_cycles: np.ndarray, p1_m: np.ndarray,
                              p2_m: np.ndarray) -> np.ndarray:
    """MW = [(f1 Phi1 - f2 Phi2)/(f1 - f2) - (f1 P1 + f2 P2)/(f1 + f2)] / lambda_WL (wide-lane cycles).

    With Phi_i = lambda_i L_i, f_i Phi_i / (f1 - f2) = c L_i / (f1 - f2), so the phase part is L1 - L2 cycles."""
    wide = np.asarray(l1_cycles, float) - np.asarray(l2_cycles, float)
    narrow_code = (F_L1 * np.asarray(p1_m, float) + F_L2 * np.asarray(p2_m, float)) / (F_L1 + F_L2)
    return wide - narrow_code / LAMBDA_WL


def _gf_residuals(t: np.ndarray, gf: np.ndarray, start: np.ndarray, idx: np.ndarray, window: int,
                  degree: int) -> tuple[np.ndarray, np.ndarray]:
    """One- and two-step GF prediction residuals at rows ``idx`` (and ``idx + 1``) from a polynomial fitted to
    the previous ``window`` rows of each row's arc (``start``: first row of the arc); NaN without a fit.

    Time is scaled by the fitted span so the normal equations stay well conditioned."""
    r1 = np.full(idx.size, np.nan)
    r2 = np.full(idx.size, np.nan)
    lags = np.arange(1, window + 1)
    prev = idx[:, None] - lags[None, :]                           # (K, W) rows before, newest first
    n_prev = np.minimum(idx - start[idx], window)
    valid = lags[None, :] <= n_prev[:, None]
    prev = np.where(valid, prev, idx[:, None])
    nxt = np.minimum(idx + 1, len(t) - 1)
    for q in range(degree + 1):
        rows = np.flatnonzero((np.minimum(n_prev - 1, degree) == q) & (n_prev >= 1))
        if rows.size == 0:
            continue
        k, p, w = idx[rows], prev[rows], valid[rows].astype(float)
        oldest = p[np.arange(rows.size), n_prev[rows] - 1]
        scale = np.maximum(t[k] - t[oldest], 1e-9)
        tau = (t[p] - t[k][:, None]) / scale[:, None]              # in [-1, 0)
        a = tau[..., None] ** np.arange(q + 1)                      # (K, W, q+1)
        normal = np.einsum("kwi,kw,kwj->kij", a, w, a)
        rhs = np.einsum("kwi,kw,kw->ki", a, w, gf[p])
        coef = np.linalg.solve(normal, rhs[..., None])[..., 0]
        r1[rows] = gf[k] - coef[:, 0]
        tau_next = ((t[nxt[rows]] - t[k]) / scale)[:, None] ** np.arange(q + 1)
        r2[rows] = gf[nxt[rows]] - np.einsum("ki,ki->k", tau_next, coef)
    return r1, r2


def _window_rms(r: np.ndarray, start: np.ndarray, idx: np.ndarray, n: int) -> np.ndarray:
    """RMS of ``r`` over the up to ``n`` rows before each of ``idx`` in its arc (finite values only); NaN if none."""
    finite = np.isfinite(r)
    c2 = np.concatenate(([0.0], np.cumsum(np.where(finite, r, 0.0) ** 2)))
    cn = np.concatenate(([0], np.cumsum(finite)))
    lo = np.maximum(idx - n, start[idx])
    count = cn[idx] - cn[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, np.sqrt((c2[idx] - c2[lo]) / np.maximum(count, 1)), np.nan)


def _mw_deviation(mw: np.ndarray, start: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                               np.ndarray]:
    """Deviation of rows ``idx`` and ``idx + 1`` from the mean of the arc's rows before ``idx``, and the
    scatter (sample standard deviation, NaN below two rows) of those rows x sqrt(1 + 1/n)."""
    ref = mw[start[idx]]                                           # arc's first value: keeps the sums small
    x = mw - mw[start]
    c1 = np.concatenate(([0.0], np.cumsum(x)))
    c2 = np.concatenate(([0.0], np.cumsum(x * x)))
    lo = start[idx]
    n = (idx - lo).astype(float)
    s1, s2 = c1[idx] - c1[lo], c2[idx] - c2[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / n + ref
        var = (s2 - s1 * s1 / n) / (n - 1)
        scatter = np.where(n >= 2, np.sqrt(np.maximum(var, 0.0) * (1.0 + 1.0 / n)), np.nan)
    nxt = np.minimum(idx + 1, len(mw) - 1)
    return mw[idx] - mean, mw[nxt] - mean, scatter


def _pass_scatter(mw: np.ndarray, prn: np.ndarray) -> np.ndarray:
    """Per row, its satellite's robust MW noise: 1.4826 median|MW_k - MW_k-1| / sqrt(2) over its record (the
    few slips are outliers to the median); the prior for arcs too young to have a scatter of their own."""
    out = np.zeros(len(mw))
    bounds = np.flatnonzero(np.r_[True, prn[1:] != prn[:-1], True]) if len(mw) else np.zeros(1, int)
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        if b - a > 1:
            out[a:b] = 1.4826 * np.median(np.abs(np.diff(mw[a:b]))) / np.sqrt(2.0)
    return out


def _jump_tests(t, gf, mw, start, last, idx, o: ArcOptions, mw_prior) -> tuple[np.ndarray, np.ndarray]:
    """GF and MW break flags at rows ``idx`` given each row's arc start (``last``: row ends its arc)."""
    r1, r2 = _gf_residuals(t, gf, start, idx, o.gf_window, o.gf_degree)
    residual = np.full(len(t), np.nan)                             # rows before idx in its arc are in idx
    residual[idx] = r1
    scatter = _window_rms(residual, start, idx, o.gf_scatter_epochs)
    gf_thr = np.fmax(o.gf_threshold_m, o.gf_sigma_factor * scatter)
    alone = last[idx]
    with np.errstate(invalid="ignore"):
        step = (np.abs(r2) > gf_thr) & (np.sign(r2) == np.sign(r1))
        gf_fire = (np.abs(r1) > gf_thr) & (alone | step) & (idx - start[idx] >= o.gf_window)
        d1, d2, sd = _mw_deviation(mw, start, idx)
        n = np.maximum(idx - start[idx], 1)
        mw_thr = np.fmax(o.mw_threshold_cycles, o.mw_sigma_factor * np.fmax(sd, mw_prior[idx] * np.sqrt(1 + 1 / n)))
        mw_next = mw[np.minimum(idx + 1, len(mw) - 1)]
        confirm = (np.abs(d2) > mw_thr) & (np.sign(d2) == np.sign(d1)) & (np.abs(mw_next - mw[idx]) < mw_thr)
        mw_fire = (np.abs(d1) > mw_thr) & (alone | confirm) & (idx > start[idx])
    return gf_fire, mw_fire



def segment_arcs(obs: ObsLog, options: ArcOptions | None = None) -> ArcSegmentation:
    """Split every GPS satellite's phase in ``obs`` into continuous arcs (module docstring)."""
    o = options or ArcOptions()
    m = len(obs)
    l1, lli1 = _signal(obs, L1_CODES)
    l2, lli2 = _signal(obs, L2_CODES)
    p1, _ = _signal(obs, P1_CODES + CA_CODES)
    p2, _ = _signal(obs, P2_CODES)
    gf_all = geometry_free_m(l1, l2)
    mw_all = melbourne_wuebbena_cycles(l1, l2, p1, p2)
    usable = obs.gps_rows() & np.isfinite(gf_all) & np.isfinite(mw_all)

    rows = np.flatnonzero(usable)
    rows = rows[np.lexsort((obs.t[rows], obs.prn[rows]))]          # satellite order: PRN, then time
    t, prn = obs.t[rows], np.asarray(obs.prn)[rows].astype(np.int64)
    gf, mw = gf_all[rows], mw_all[rows]
    n = rows.size
    reason = np.full(n, "", dtype="<U5")
    first = np.r_[True, prn[1:] != prn[:-1]] if n else np.zeros(0, bool)
    gap = np.r_[False, np.diff(t) > o.max_gap_s] & ~first if n else np.zeros(0, bool)
    lost = (lli1 | lli2)[rows] & o.use_lli
    reason[gap] = "gap"
    reason[lost & ~first] = "lli"
    reason[first] = "first"

    mw_prior = _pass_scatter(mw, prn)
    all_rows = np.arange(n)
    idx = all_rows
    while idx.size:
        brk = reason != ""
        start = np.maximum.accumulate(np.where(brk, all_rows, 0))
        last = np.r_[brk[1:], True]
        gf_fire, mw_fire = _jump_tests(t, gf, mw, start, last, idx, o, mw_prior)
        fire = (gf_fire | mw_fire) & ~brk[idx]
        if not fire.any():
            break
        hit = idx[fire]
        arc_of_hit = start[hit]
        _, first_hit = np.unique(arc_of_hit, return_index=True)
        new = hit[first_hit]
        reason[new] = np.where(gf_fire[fire][first_hit], "gf", "mw")
        bounds = np.flatnonzero(np.r_[reason != "", True])
        ends = bounds[np.searchsorted(bounds, new, side="right")]
        idx = np.concatenate([all_rows[a:b] for a, b in zip(new, ends, strict=True)])

    brk = reason != ""
    arc_index = np.cumsum(brk) - 1
    lengths = np.bincount(arc_index, minlength=int(brk.sum())) if n else np.zeros(0, int)
    good = lengths >= o.min_arc_epochs
    renumber = np.where(good, np.cumsum(good) - 1, -1)
    arc = np.full(m, -1, dtype=np.int64)
    arc[rows] = renumber[arc_index] if n else arc[rows]
    starts = np.flatnonzero(brk)
    slips = brk & (reason != "first")
    return ArcSegmentation(arc=arc, n_arcs=int(good.sum()), arc_prn=prn[starts][good],
                           arc_start_reason=reason[starts][good].astype(str), slip_t=t[slips], slip_prn=prn[slips],
                           slip_reason=reason[slips].astype(str),
                           gf_m=np.where(obs.gps_rows(), gf_all, np.nan), mw_cycles=np.where(obs.gps_rows(),
                                                                                             mw_all, np.nan))
