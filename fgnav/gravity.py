"""Earth gravity models with their gradient dg/dr.

Three models, one place:

- :class:`ZonalGravity`: point mass plus the zonal harmonics J2..J6 (EGM2008 values), with the analytic
  gravity gradient, in a frame whose z axis is the Earth's rotation pole. Fast for single (3,) vectors.
- :class:`EstimatorGravity`: the estimators' model in J2000; the zonal field about the true pole of date
  of the run's epoch (``fgnav.frames.pole_of_date_rotation``), constant over a run.
- :class:`SphericalHarmonicGravity`: the EGM2008 field to degree and order 90 in ITRF, for the truth and
  the orbit dynamics of free-fall estimation.

Coefficients: NGA EGM2008, tide-free, fully normalised, shipped to degree and order 90 in
``fgnav/data/egm2008_tide_free_90.txt``
(GM = 3.986004415e14 m^3/s^2, a = 6378136.3 m).

Units: SI throughout (m, m/s^2, 1/s^2). Accelerations are the gradient of the potential V (V > 0, the
geodesy sign convention: g = grad V).
"""

from __future__ import annotations

import math
from functools import lru_cache
from importlib import resources

import numpy as np
from numpy.polynomial import legendre as _legendre

from fgnav.constants import GM_EGM2008, GM_WGS84, RADIUS_EGM2008, RADIUS_WGS84
from fgnav.errors import FgnavInputError

_COEFFICIENT_FILE = "egm2008_tide_free_90.txt"
_MAX_ZONAL_DEGREE = 6


@lru_cache(maxsize=1)
def _egm2008_table() -> np.ndarray:
    text = resources.files("fgnav").joinpath("data", _COEFFICIENT_FILE).read_text(encoding="ascii")
    rows = [line.split() for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    return np.array(rows, dtype=float)


def egm2008_max_degree() -> int:
    """Highest degree of the EGM2008 coefficients shipped with fgnav."""
    return int(_egm2008_table()[:, 0].max())


def egm2008_coefficients(degree: int = 20, order: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """EGM2008 tide-free fully normalised coefficients Cbar_nm, Sbar_nm as (degree+1, degree+1) arrays.

    Row n, column m; Cbar_00 = 1, degree 1 zero; entries with m > order are zero. Reference: Pavlis et al.
    (2012), JGR 117, B04406; the shipped file names its source.
    """
    order = degree if order is None else order
    nmax = egm2008_max_degree()
    if not (0 <= degree <= nmax):
        raise FgnavInputError(f"{_COEFFICIENT_FILE}: degree {degree} outside the shipped range 0..{nmax}")
    if not (0 <= order <= degree):
        raise FgnavInputError(f"{_COEFFICIENT_FILE}: order {order} outside 0..degree ({degree})")
    c = np.zeros((degree + 1, degree + 1))
    s = np.zeros((degree + 1, degree + 1))
    c[0, 0] = 1.0
    table = _egm2008_table()
    n, m = table[:, 0].astype(int), table[:, 1].astype(int)
    keep = (n <= degree) & (m <= order)
    c[n[keep], m[keep]] = table[keep, 2]
    s[n[keep], m[keep]] = table[keep, 3]
    return c, s


def egm2008_zonal_j(degree: int = _MAX_ZONAL_DEGREE) -> np.ndarray:
    """Unnormalised zonal coefficients J_n = -sqrt(2n+1) Cbar_n0 of EGM2008, index n (J_0 = J_1 = 0).

    Referred to the EGM2008 radius 6378136.3 m (J2 = 1.0826358e-3).
    """
    c, _ = egm2008_coefficients(degree, 0)
    j = -np.sqrt(2.0 * np.arange(degree + 1) + 1.0) * c[:, 0]
    j[:2] = 0.0
    return j


def _as_positions(r, name: str) -> tuple[np.ndarray, bool]:
    """(N,3) float array from (3,) or (N,3) input, and whether the input was a single vector."""
    arr = np.asarray(r, dtype=float)
    if arr.ndim == 1 and arr.shape[0] == 3:
        return arr[None, :], True
    if arr.ndim == 2 and arr.shape[1] == 3:
        return arr, False
    raise FgnavInputError(f"gravity: {name} must have shape (3,) or (N,3), got shape {arr.shape}")


def _powers(x: np.ndarray, kmax: int) -> np.ndarray:
    """x^0 .. x^kmax (N, kmax + 1) by repeated products."""
    out = np.empty((len(x), kmax + 1))
    out[:, 0] = 1.0
    for j in range(1, kmax + 1):
        out[:, j] = out[:, j - 1] * x
    return out


def _j2_scalars(gm: float, k: float, q, u, accel_only: bool = False) -> tuple:
    """The closed-form scalars (V, alpha, beta, gamma, delta, eps) of point mass + J2 (K = GM J2 R^2) from 1/r ``q``
    and the pole cosine ``u`` (floats or arrays alike); ``accel_only``: (alpha, beta), the acceleration's pair."""
    q2 = q * q
    q3 = q2 * q
    q5 = q3 * q2
    u2 = u * u
    alpha = -3.0 * k * u * q3 * q
    beta = -gm * q3 + 0.5 * k * q5 * (15.0 * u2 - 3.0)
    if accel_only:
        return alpha, beta
    v = gm * q + 0.5 * k * q3 * (1.0 - 3.0 * u2)
    gamma = -3.0 * k * q5
    delta = 15.0 * k * u * q5 * q
    eps = 3.0 * gm * q5 + 0.5 * k * q5 * q2 * (15.0 - 105.0 * u2)
    return v, alpha, beta, gamma, delta, eps


class ZonalGravity:
    """Point mass plus zonal harmonics J2..J_degree (degree <= 6), with the analytic gravity gradient.

    Potential (frame with z along the pole ``p``; u = p.r / |r|, the sine of the geocentric latitude):

        V(r) = GM/r [1 - sum_{n=2}^{degree} J_n (R/r)^n P_n(u)]

    with P_n the Legendre polynomials and J_n the EGM2008 values (J_n = -sqrt(2n+1) Cbar_n0), rescaled
    to the reference radius R used here (J_n R^n is the invariant), so the field is EGM2008's zonal part
    for any choice of R; GM is the caller's (default WGS84, 3.986004418e14).

    Writing V as a sum of monomials z^k r^-m gives closed forms for every order of derivative:

        g = grad V = alpha p + beta r
        dg/dr = gamma p p^T + delta (r p^T + p r^T) + beta I + eps r r^T        (symmetric, trace 0)

    with scalar alpha, beta, gamma, delta, eps functions of (|r|, u). J2 only has its own closed form.

    Parameters: ``degree`` 0 (point mass) or 2..6; ``gm`` in m^3/s^2; ``radius`` in m; ``pole`` the unit
    vector of the rotation axis in the input frame (default (0, 0, 1): ECEF / true-of-date);
    ``zonal_j`` replaces the EGM2008 values by J_n (index n, referred to ``radius``), e.g. a normal field.
    Inputs (3,) or (N,3) m; outputs (3,) / (3,3) or (N,3) / (N,3,3).
    """

    def __init__(
        self,
        degree: int = 2,
        gm: float = GM_WGS84,
        radius: float = RADIUS_WGS84,
        *,
        pole=None,
        zonal_j=None,
    ) -> None:
        if degree not in (0, 2, 3, 4, 5, 6):
            raise FgnavInputError(f"ZonalGravity: degree must be 0 or 2..{_MAX_ZONAL_DEGREE}, got {degree!r}")
        if not (gm > 0.0 and radius > 0.0):
            raise FgnavInputError(f"ZonalGravity: gm and radius must be positive, got gm={gm}, radius={radius}")
        self.degree = int(degree)
        self.gm = float(gm)
        self.radius = float(radius)
        p = np.array([0.0, 0.0, 1.0]) if pole is None else np.asarray(pole, dtype=float).reshape(-1)
        if p.shape != (3,) or not abs(np.linalg.norm(p) - 1.0) < 1e-12:
            raise FgnavInputError(f"ZonalGravity: pole must be a unit 3-vector, got {pole!r}")
        self.pole = p
        self._pole_tuple = tuple(float(v) for v in p)
        j_egm = egm2008_zonal_j(_MAX_ZONAL_DEGREE)
        n_idx = np.arange(_MAX_ZONAL_DEGREE + 1)
        # J_n R^n is invariant under a change of reference radius.
        self.j = np.where(n_idx <= self.degree, j_egm * (RADIUS_EGM2008 / self.radius) ** n_idx, 0.0)
        if zonal_j is not None:
            j_user = np.zeros(_MAX_ZONAL_DEGREE + 1)
            given = np.asarray(zonal_j, dtype=float).reshape(-1)[: _MAX_ZONAL_DEGREE + 1]
            j_user[: given.size] = given
            self.j = np.where((n_idx >= 2) & (n_idx <= self.degree), j_user, 0.0)
        self._k_j2 = float(self.gm * self.j[2] * self.radius**2)
        self._build_tables()

    def _build_tables(self) -> None:
        """Polynomial tables in u for the potential and the five gradient scalars, per degree."""
        degrees = [0] + list(range(2, self.degree + 1))
        kmax = max(degrees)
        # ctil[n][k]: coefficient of u^k in P~_n(u) = -J_n P_n(u) (P~_0 = 1).
        tables = {name: np.zeros((len(degrees), kmax + 1)) for name in ("v", "al", "be", "ga", "de", "ep")}
        self._scalar_terms = []
        for row, n in enumerate(degrees):
            if n == 0:
                ctil = np.array([1.0])
            else:
                ctil = -self.j[n] * _legendre.leg2poly(np.eye(n + 1)[n])
            per_degree = {name: np.zeros(kmax + 1) for name in tables}
            for k, c in enumerate(ctil):
                if c == 0.0:
                    continue
                m = n + 1 + k
                per_degree["v"][k] += c
                if k >= 1:
                    per_degree["al"][k - 1] += c * k
                    per_degree["de"][k - 1] += -c * m * k
                per_degree["be"][k] += -c * m
                if k >= 2:
                    per_degree["ga"][k - 2] += c * k * (k - 1)
                per_degree["ep"][k] += c * m * (m + 2)
            for name in tables:
                tables[name][row] = per_degree[name]
            self._scalar_terms.append(
                (n, tuple(tuple(float(v) for v in per_degree[name][::-1]) for name in
                          ("v", "al", "be", "ga", "de", "ep")))
            )
        self._degrees = np.array(degrees)
        self._kmax = kmax
        self._tables = tables

    # ---------------------------------------------------------------- scalar (single vector) paths
    def _scalars_one(self, x: float, y: float, z: float) -> tuple[float, ...]:
        """(V, alpha, beta, gamma, delta, eps) at one point, pure Python floats."""
        px, py, pz = self._pole_tuple
        r2 = x * x + y * y + z * z
        q = 1.0 / math.sqrt(r2)
        u = (px * x + py * y + pz * z) * q
        gm = self.gm
        if self.degree == 2:
            return _j2_scalars(gm, self._k_j2, q, u)
        aq = self.radius * q
        sums = [0.0] * 6
        for n, polys in self._scalar_terms:
            sn = aq**n
            for i, coeffs in enumerate(polys):
                acc = 0.0
                for c in coeffs:
                    acc = acc * u + c
                sums[i] += sn * acc
        q2 = q * q
        return (
            gm * q * sums[0],
            gm * q2 * sums[1],
            gm * q2 * q * sums[2],
            gm * q2 * q * sums[3],
            gm * q2 * q2 * sums[4],
            gm * q2 * q2 * q * sums[5],
        )

    def _accel_one(self, x: float, y: float, z: float) -> np.ndarray:
        _, alpha, beta, _, _, _ = self._scalars_one(x, y, z)
        px, py, pz = self._pole_tuple
        return np.array((alpha * px + beta * x, alpha * py + beta * y, alpha * pz + beta * z))

    def _accel_gradient_one(self, x: float, y: float, z: float) -> tuple[np.ndarray, np.ndarray]:
        _, alpha, beta, gamma, delta, eps = self._scalars_one(x, y, z)
        px, py, pz = self._pole_tuple
        gpx, gpy, gpz = gamma * px, gamma * py, gamma * pz
        # Row i of dg/dr: gamma p_i p + delta (x_i p + p_i x) + beta e_i + eps x_i x.
        dx, dy, dz = delta * x, delta * y, delta * z
        ex, ey, ez = eps * x, eps * y, eps * z
        g00 = gpx * px + 2.0 * dx * px + beta + ex * x
        g11 = gpy * py + 2.0 * dy * py + beta + ey * y
        g22 = gpz * pz + 2.0 * dz * pz + beta + ez * z
        g01 = gpx * py + dx * py + dy * px + ex * y
        g02 = gpx * pz + dx * pz + dz * px + ex * z
        g12 = gpy * pz + dy * pz + dz * py + ey * z
        accel = np.array((alpha * px + beta * x, alpha * py + beta * y, alpha * pz + beta * z))
        grad = np.array((g00, g01, g02, g01, g11, g12, g02, g12, g22)).reshape(3, 3)
        return accel, grad

    # ---------------------------------------------------------------- vectorised path
    _SCALARS = (("v", 1), ("al", 2), ("be", 3), ("ga", 3), ("de", 4), ("ep", 5))
    """The closed-form scalars (V, alpha, beta, gamma, delta, eps) and the power of 1/r of each."""

    def _scalars_many(self, r: np.ndarray, names: tuple[str, ...] = ("v", "al", "be", "ga", "de", "ep")
                      ) -> tuple[np.ndarray, ...]:
        """The scalars ``names`` (:data:`_SCALARS`) at the points r (N,3), in that order."""
        q = 1.0 / np.sqrt(np.einsum("ij,ij->i", r, r))
        u = (r @ self.pole) * q
        if self.degree == 2:
            return self._scalars_many_j2(q, u, names)
        upow = _powers(u, self._kmax)
        spow = _powers(self.radius * q, int(self._degrees[-1]))[:, self._degrees]
        qpow = _powers(q, 5)
        out = []
        for name, qp in self._SCALARS:
            if name not in names:
                continue
            poly = np.einsum("ij,ij->i", spow @ self._tables[name], upow)
            out.append(self.gm * qpow[:, qp] * poly)
        return tuple(out)

    def _scalars_many_j2(self, q: np.ndarray, u: np.ndarray, names: tuple[str, ...]) -> tuple[np.ndarray, ...]:
        """The closed-form J2 scalars ``names`` at many points (1/r ``q``, pole cosine ``u``)."""
        if names == ("al", "be"):  # the acceleration's pair alone
            return _j2_scalars(self.gm, self._k_j2, q, u, accel_only=True)
        scalars = dict(zip((name for name, _ in self._SCALARS), _j2_scalars(self.gm, self._k_j2, q, u), strict=True))
        return tuple(scalars[name] for name, _ in self._SCALARS if name in names)

    # ---------------------------------------------------------------- public API
    def potential(self, r) -> np.ndarray | float:
        """Gravitational potential V (m^2/s^2, positive) at r (m): float for (3,), (N,) for (N,3)."""
        pts, single = _as_positions(r, "r")
        if single:
            return self._scalars_one(*pts[0].tolist())[0]
        return self._scalars_many(pts, ("v",))[0]

    def accel(self, r) -> np.ndarray:
        """Gravitational acceleration g = grad V (m/s^2) at r (m), (3,) or (N,3), same frame as r."""
        if type(r) is np.ndarray and r.shape == (3,):
            return self._accel_one(*r.tolist())
        pts, single = _as_positions(r, "r")
        if single:
            return self._accel_one(*pts[0].tolist())
        alpha, beta = self._scalars_many(pts, ("al", "be"))
        return alpha[:, None] * self.pole + beta[:, None] * pts

    def gradient(self, r) -> np.ndarray:
        """Gravity gradient dg/dr (1/s^2, symmetric, trace 0) at r (m): (3,3) or (N,3,3)."""
        return self.accel_and_gradient(r)[1]

    def accel_and_gradient(self, r) -> tuple[np.ndarray, np.ndarray]:
        """(g, dg/dr) at r in one evaluation: ((3,), (3,3)) or ((N,3), (N,3,3))."""
        if type(r) is np.ndarray and r.shape == (3,):
            return self._accel_gradient_one(*r.tolist())
        pts, single = _as_positions(r, "r")
        if single:
            return self._accel_gradient_one(*pts[0].tolist())
        alpha, beta, gamma, delta, eps = self._scalars_many(pts, ("al", "be", "ga", "de", "ep"))
        p = self.pole
        accel = alpha[:, None] * p + beta[:, None] * pts
        xp = pts[:, :, None] * p[None, None, :]
        grad = (
            gamma[:, None, None] * np.outer(p, p)[None]
            + delta[:, None, None] * (xp + xp.transpose(0, 2, 1))
            + beta[:, None, None] * np.eye(3)[None]
            + eps[:, None, None] * (pts[:, :, None] * pts[:, None, :])
        )
        return accel, grad


class EstimatorGravity:
    """The estimators' gravity model in J2000: point mass + zonal J2..J_degree about the pole of date.

    The zonal field is symmetric about the Earth's rotation axis, so it needs only the pole direction:
    p = R^T e_z with R = ``fgnav.frames.pole_of_date_rotation(epoch_gps_s)`` (J2000 -> true equator of
    date), held constant over a run (the pole moves by ~0.1 arcsec per day). The formulas of
    :class:`ZonalGravity` are then evaluated directly in J2000, equivalent to rotating into the true-of-date
    frame and back: g_J2000(r) = R^T g_TOD(R r), G_J2000 = R^T G_TOD R.

    GM and the reference radius default to EGM2008's (3.986004415e14 m^3/s^2, 6378136.3 m), the constants
    of the truth field, so the estimators' model is exactly the zonal part of the truth gravity.
    ``rotation`` (optional, (3,3)) replaces the frames call (for tests or a known matrix).
    ``.accel(r_eci)``, ``.gradient(r_eci)``, ``.accel_and_gradient(r_eci)`` take (3,) or (N,3) m.
    """

    def __init__(
        self,
        epoch_gps_s: int,
        degree: int = 2,
        gm: float = GM_EGM2008,
        radius: float = RADIUS_EGM2008,
        *,
        rotation=None,
    ) -> None:
        if rotation is None:
            from fgnav import frames

            rotation = frames.pole_of_date_rotation(epoch_gps_s)
        rot = np.asarray(rotation, dtype=float)
        if rot.shape != (3, 3) or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-12):
            raise FgnavInputError(f"EstimatorGravity: rotation must be a (3,3) rotation matrix, got {rotation!r}")
        self.epoch_gps_s = int(epoch_gps_s)
        self.rotation_j2000_to_tod = rot
        pole = rot[2, :] / np.linalg.norm(rot[2, :])
        self._zonal = ZonalGravity(degree, gm, radius, pole=pole)
        self.degree = self._zonal.degree
        self.pole_eci = self._zonal.pole

    def potential(self, r_eci) -> np.ndarray | float:
        """Gravitational potential V (m^2/s^2) at r_eci (m), (3,) or (N,3)."""
        return self._zonal.potential(r_eci)

    def accel(self, r_eci) -> np.ndarray:
        """Gravitational acceleration (m/s^2, J2000) at r_eci (m, J2000), (3,) or (N,3)."""
        return self._zonal.accel(r_eci)

    def gradient(self, r_eci) -> np.ndarray:
        """Gravity gradient dg/dr (1/s^2, J2000) at r_eci (m), (3,3) or (N,3,3)."""
        return self._zonal.accel_and_gradient(r_eci)[1]

    def accel_and_gradient(self, r_eci) -> tuple[np.ndarray, np.ndarray]:
        """(g, dg/dr) in J2000 at r_eci (m): ((3,), (3,3)) or ((N,3), (N,3,3))."""
        return self._zonal.accel_and_gradient(r_eci)


class SphericalHarmonicGravity:
    """EGM2008 spherical-harmonic gravity field to degree and order 90, in ITRF (Earth-fixed), vectorised.

    Potential (geodesy convention, fully normalised coefficients Cbar_nm, Sbar_nm of EGM2008 tide-free):

        V = GM/r sum_{n=0}^{N} (a/r)^n sum_{m=0}^{min(n,M)} Pbar_nm(sin phi) (Cbar_nm cos m lam + Sbar_nm sin m lam)

    Evaluation (pole-free, Cartesian): the solid harmonics E_nm = V_nm + i W_nm = (a/r)^{n+1} P_nm(sin phi)
    e^{i m lam} of Cunningham (1970) as in Montenbruck & Gill, Satellite Orbits (2000), sec. 3.2.4 (their
    recursions 3.30-3.31 for V_nm, W_nm, written for the complex pair). Their derivative identities, in
    complex form with D+- = d/dx +- i d/dy and orders m < 0 through E_{n,-m} = (-1)^m (n-m)!/(n+m)! E*_nm,

        a D+ E_nm = -E_{n+1,m+1},  a D- E_nm = (n-m+1)(n-m+2) E_{n+1,m-1},  a dE_nm/dz = -(n-m+1) E_{n+1,m},

    give the acceleration (M&G eq. 3.33) from degree N+1 and, applied twice, the gravity gradient exactly
    from degree N+2 (trace zero by construction). The unnormalised recursion is exact to rounding for
    the degrees used here: the largest terms, V_nn ~ (2n-1)!! (a/r)^(n+1) ~ 1e168 and the normalisation
    factors ~ 1/sqrt((2n)!) ~ 1e-169 at n = 92 (taken as a root of a log-gamma ratio), stay inside the
    float64 range (limit N <= 100). The shipped coefficients go to degree 90. Every output (V, g, dg/dr)
    is linear in the (V_nm, W_nm): the identities above are folded once into a real matrix per output
    set, so a batch costs the recursion (vectorised over
    points, chunked to stay in cache) plus one matrix product.

    ``coefficients`` (optional, (Cbar, Sbar) square arrays) replaces EGM2008, e.g. a truncated field.
    ``.accel(r_ecef) -> (N,3)`` m/s^2, ``.gradient(r_ecef) -> (N,3,3)`` 1/s^2, ``.potential(r_ecef) -> (N,)``
    m^2/s^2, ``.accel_and_gradient``; inputs (3,) or (N,3) in m (a (3,) input gives (3,) / (3,3)).
    """

    _CHUNK = 2048

    def __init__(
        self,
        degree: int = 20,
        order: int = 20,
        gm: float = GM_EGM2008,
        radius: float = RADIUS_EGM2008,
        *,
        coefficients: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        if coefficients is None:
            if not (0 <= order <= degree <= egm2008_max_degree()):
                raise FgnavInputError(
                    f"SphericalHarmonicGravity: need 0 <= order <= degree <= {egm2008_max_degree()}, "
                    f"got degree={degree!r}, order={order!r}"
                )
            cbar, sbar = egm2008_coefficients(degree, order)
        else:
            cbar, sbar = (np.asarray(a, dtype=float) for a in coefficients)
            if cbar.shape != sbar.shape or cbar.ndim != 2 or cbar.shape[0] != cbar.shape[1]:
                raise FgnavInputError(f"SphericalHarmonicGravity: coefficients must be two equal square arrays, "
                                      f"got {cbar.shape} and {sbar.shape}")
            if not (0 <= order <= degree <= cbar.shape[0] - 1):
                raise FgnavInputError(f"SphericalHarmonicGravity: degree {degree} / order {order} do not fit "
                                      f"coefficients of shape {cbar.shape}")
            cbar = cbar[: degree + 1, : degree + 1].copy()
            sbar = sbar[: degree + 1, : degree + 1].copy()
            cbar[:, order + 1:] = 0.0
            sbar[:, order + 1:] = 0.0
        if degree > 100:
            raise FgnavInputError(f"SphericalHarmonicGravity: degree {degree} > 100 is not supported")
        self.degree = int(degree)
        self.order = int(order)
        self.gm = float(gm)
        self.radius = float(radius)
        # Unnormalised K_nm = Nbar_nm (Cbar_nm - i Sbar_nm), Nbar_nm = sqrt((2 - d_m0)(2n+1)(n-m)!/(n+m)!),
        # so that V = GM/a Re sum K_nm E_nm.
        k = np.zeros((degree + 1, order + 1), dtype=complex)
        for n in range(degree + 1):
            for m in range(min(n, order) + 1):
                # sqrt((n-m)!/(n+m)!) through its logarithm: the ratio itself underflows (1/180! < 1e-308).
                root_ratio = math.exp(0.5 * (math.lgamma(n - m + 1) - math.lgamma(n + m + 1)))
                k[n, m] = math.sqrt((2.0 - (m == 0)) * (2 * n + 1)) * root_ratio * (cbar[n, m] - 1j * sbar[n, m])
        self._k = k
        self._layouts = {}
        for extra in (0, 1, 2):
            offsets, fa, fb, full_index = self._packed_layout(extra)
            rows = self._output_rows(extra)
            half = rows.shape[1] // 2
            table = np.ascontiguousarray(np.concatenate([rows[:, full_index], rows[:, half + full_index]], axis=1))
            self._layouts[extra] = (table, offsets, fa, fb)

    def _output_rows(self, extra: int) -> np.ndarray:
        """Real matrix mapping the stacked (V_nm, W_nm) to the outputs, for E to degree N + extra.

        extra 0: [V]; extra 1: [gx, gy, gz]; extra 2: [gx, gy, gz, gxx, gyy, gzz, gxy, gxz, gyz], each in
        units of GM/a (potential), GM/a^2 (acceleration), GM/a^3 (gradient).
        """
        nd, mo = self.degree, self.order
        ne, me = nd + extra, min(mo + extra, nd + extra)
        n_src = np.arange(nd + 1)[:, None]
        m_src = np.arange(mo + 1)[None, :]
        d = (n_src - m_src).astype(float)
        k = self._k

        def combo(parts):
            """Q (on E) and Qc (on conj E) for sum over parts (factor, dn, dm) of factor_nm E_{n+dn, m+dm}."""
            q = np.zeros((ne + 1, me + 1), dtype=complex)
            qc = np.zeros((ne + 1, me + 1), dtype=complex)
            for factor, dn, dm in parts:
                for n in range(nd + 1):
                    for m in range(min(n, mo) + 1):
                        c = factor[n, m]
                        if c == 0:
                            continue
                        n2, m2 = n + dn, m + dm
                        if m2 >= 0:
                            q[n2, m2] += c
                        else:
                            # E_{n,-j} = (-1)^j (n-j)!/(n+j)! conj(E_{n,j})
                            j = -m2
                            qc[n2, j] += c * (-1) ** j * math.exp(math.lgamma(n2 - j + 1) - math.lgamma(n2 + j + 1))
            return q, qc

        def row(parts, take):
            q, qc = combo(parts)
            if take == "re":
                return np.concatenate([(q + qc).real.ravel(), (-(q - qc).imag).ravel()])
            return np.concatenate([(q + qc).imag.ravel(), (q - qc).real.ravel()])

        if extra == 0:
            return row([(k, 0, 0)], "re")[None, :]
        plus = (-k, 1, 1)
        minus = (k * (d + 1) * (d + 2), 1, -1)
        zed = (-k * (d + 1), 1, 0)

        def half(part):
            return (0.5 * part[0], part[1], part[2])

        def neg(part):
            return (-part[0], part[1], part[2])

        rows = [
            row([half(plus), half(minus)], "re"),
            row([half(plus), neg(half(minus))], "im"),
            row([zed], "re"),
        ]
        if extra == 2:
            pp = (k, 2, 2)
            mm = (k * (d + 1) * (d + 2) * (d + 3) * (d + 4), 2, -2)
            zz = (k * (d + 1) * (d + 2), 2, 0)
            zp = (k * (d + 1), 2, 1)
            zm = (-k * (d + 1) * (d + 2) * (d + 3), 2, -1)

            def sc(part, f):
                return (f * part[0], part[1], part[2])

            rows += [
                row([sc(pp, 0.25), sc(mm, 0.25), sc(zz, -0.5)], "re"),
                row([sc(pp, -0.25), sc(mm, -0.25), sc(zz, -0.5)], "re"),
                row([zz], "re"),
                row([sc(pp, 0.25), sc(mm, -0.25)], "im"),
                row([sc(zp, 0.5), sc(zm, 0.5)], "re"),
                row([sc(zp, 0.5), sc(zm, -0.5)], "im"),
            ]
        return np.array(rows)

    def _packed_layout(self, extra: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Offsets of row n in the packed (n, m <= min(n, mmax)) layout, the recursion factors, and the
        packed positions inside the full (n, m) grid used by the output tables."""
        nmax = self.degree + extra
        mmax = min(self.order + extra, nmax)
        lengths = np.minimum(np.arange(nmax + 1), mmax) + 1
        offsets = np.concatenate([[0], np.cumsum(lengths)])
        fa = np.zeros((offsets[-1], 1))
        fb = np.zeros((offsets[-1], 1))
        full_index = []
        for n in range(nmax + 1):
            for m in range(lengths[n]):
                full_index.append(n * (mmax + 1) + m)
                if m < n:
                    fa[offsets[n] + m, 0] = (2 * n - 1) / (n - m)
                    fb[offsets[n] + m, 0] = (n + m - 1) / (n - m)
        return offsets, fa, fb, np.array(full_index)

    def _outputs(self, pts: np.ndarray, extra: int) -> np.ndarray:
        """Rows of the output table for ``extra`` evaluated at pts: (n_out, N), unscaled."""
        table, offsets, fa, fb = self._layouts[extra]
        nmax = self.degree + extra
        mmax = min(self.order + extra, nmax)
        size = offsets[-1]
        out = np.empty((table.shape[0], pts.shape[0]))
        a = self.radius
        for start in range(0, pts.shape[0], self._CHUNK):
            p = pts[start : start + self._CHUNK]
            x, y, z = p[:, 0], p[:, 1], p[:, 2]
            r2 = x * x + y * y + z * z
            rho = a / r2
            xr, yr, zr = x * rho, y * rho, z * rho
            rr = a * rho
            # e[0] = V_nm, e[1] = W_nm, packed by degree (Montenbruck & Gill eq. 3.30-3.31).
            e = np.empty((2, size, p.shape[0]))
            v, w = e[0], e[1]
            v[0] = a / np.sqrt(r2)
            w[0] = 0.0
            for n in range(1, nmax + 1):
                o, o1, o2 = offsets[n], offsets[n - 1], offsets[max(n - 2, 0)]
                top = min(n, mmax + 1)
                row = e[:, o : o + top]
                np.multiply(e[:, o1 : o1 + top], zr, out=row)
                row *= fa[o : o + top]
                if n >= 2:
                    top2 = min(n - 1, mmax + 1)
                    row[:, :top2] -= (fb[o : o + top2] * rr) * e[:, o2 : o2 + top2]
                if n <= mmax:
                    f = 2 * n - 1
                    vp, wp = v[o1 + n - 1], w[o1 + n - 1]
                    v[o + n] = f * (xr * vp - yr * wp)
                    w[o + n] = f * (xr * wp + yr * vp)
            out[:, start : start + p.shape[0]] = table @ e.reshape(2 * size, p.shape[0])
        return out

    def potential(self, r_ecef) -> np.ndarray | float:
        """Gravitational potential V (m^2/s^2) at r_ecef (m, ITRF): float for (3,), (N,) for (N,3)."""
        pts, single = _as_positions(r_ecef, "r_ecef")
        out = self._outputs(pts, 0)[0] * (self.gm / self.radius)
        return float(out[0]) if single else out

    def accel(self, r_ecef) -> np.ndarray:
        """Gravitational acceleration (m/s^2, ITRF) at r_ecef (m, ITRF), (3,) or (N,3)."""
        pts, single = _as_positions(r_ecef, "r_ecef")
        accel = self._outputs(pts, 1).T * (self.gm / self.radius**2)
        return accel[0] if single else accel

    def gradient(self, r_ecef) -> np.ndarray:
        """Gravity gradient dg/dr (1/s^2, ITRF, symmetric, trace 0) at r_ecef (m): (3,3) or (N,3,3)."""
        return self.accel_and_gradient(r_ecef)[1]

    def accel_and_gradient(self, r_ecef) -> tuple[np.ndarray, np.ndarray]:
        """(g, dg/dr) at r_ecef (m, ITRF): ((3,), (3,3)) or ((N,3), (N,3,3))."""
        pts, single = _as_positions(r_ecef, "r_ecef")
        out = self._outputs(pts, 2)
        accel = out[:3].T * (self.gm / self.radius**2)
        gxx, gyy, gzz, gxy, gxz, gyz = out[3:] * (self.gm / self.radius**3)
        grad = np.stack([gxx, gxy, gxz, gxy, gyy, gyz, gxz, gyz, gzz], axis=-1).reshape(-1, 3, 3)
        return (accel[0], grad[0]) if single else (accel, grad)
