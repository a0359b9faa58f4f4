"""The code rows every free-fall estimator uses, screened by the single-point solution.

Each row holds the ionosphere-free code reduced to a geometric range plus the receiver clock,

    y = P_IF + c dt_sat - d_shapiro = |s - r_ant| + b + noise,

with s the satellite's phase centre at transmit time (J2000), its sigma from the elevation, and whether the
single-point solution excluded it (fault exclusion or a biased arc). The satellite states depend on the
receiver only through the light time (1 m of receiver error moves a GPS satellite by 13 um along it), so
they are computed once at the single-point antenna positions; :func:`refresh` recomputes them at better
positions. The antenna position is r_ant = r + R_ib(r, v) l_b with l_b the log's antenna offset and R_ib the
log's nominal attitude model (:func:`fgnav.attitude.orbit_frame_attitude`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fgnav.attitude import orbit_frame_attitude
from fgnav.constants import GM_WGS84
from fgnav.errors import FgnavInputError
from fgnav.estimate import MeasStatus
from fgnav.gnss.code_model import elevation
from fgnav.gnssobs.code import iono_free_code
from fgnav.gnssobs.options import OrbitOptions
from fgnav.gnssobs.satellites import SatelliteModel
from fgnav.gnssobs.spp import SppOptions, SppSolution, solve_spp
from fgnav.gnssobs.weights import code_sigma
from fgnav.runlog import RunLog


@dataclass
class PreparedCode:
    """Code rows (M) over epochs (E) ready for an orbit estimator; see the module docstring."""

    t: np.ndarray
    epoch: np.ndarray
    epochs: np.ndarray
    prn: np.ndarray
    code: np.ndarray
    y: np.ndarray
    sat_pos: np.ndarray
    sigma: np.ndarray
    elevation: np.ndarray
    screened: np.ndarray
    spp: SppSolution
    satellites: SatelliteModel
    antenna_offset_b: np.ndarray
    attitude_model: str
    options: SppOptions
    interval_s: float

    def __len__(self) -> int:
        return len(self.t)

    def antenna_offset_eci(self, r_eci: np.ndarray, v_eci: np.ndarray) -> np.ndarray:
        """R_ib(r, v) l_b (N,3): the antenna offset in J2000 at the given centre-of-mass states."""
        return np.einsum("nij,j->ni", orbit_frame_attitude(self.attitude_model, r_eci, v_eci),
                         self.antenna_offset_b)

    def refresh(self, r_ant_rows: np.ndarray) -> None:
        """Recompute satellite states, ``y``, elevations and sigmas at antenna positions (M,3) per row."""
        sats = self.satellites.transmit(self.t, self.prn, r_ant_rows)
        self._set_rows(sats, r_ant_rows)

    def _set_rows(self, sats, r_ant_rows: np.ndarray) -> None:
        self.sat_pos = sats.sat_pos_eci
        self.y = self.code + sats.sat_clock_m - sats.path_delay_m
        u = self.sat_pos - r_ant_rows
        ok = np.all(np.isfinite(u), axis=1)
        self.elevation = np.full(len(u), np.nan)
        self.elevation[ok] = elevation(r_ant_rows[ok], u[ok] / np.linalg.norm(u[ok], axis=1, keepdims=True))
        self.sigma = code_sigma(self.elevation, self.options.sigma_floor, self.options.sigma_horizon)


def rows_by_epoch(epoch: np.ndarray, n_epochs: int) -> list[np.ndarray]:
    """The row indices of each epoch 0..n_epochs-1 (rows in their original order within an epoch), from the
    epoch index of every row."""
    order = np.argsort(epoch, kind="stable")
    bounds = np.searchsorted(epoch[order], np.arange(n_epochs + 1))
    return [order[bounds[e]:bounds[e + 1]] for e in range(n_epochs)]


def central_velocity(t: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Velocities (E,3) of an orbit sampled at times ``t`` (E,) from central differences of its positions,
    with the truncation of the central difference removed on a two-body orbit; at the two ends, the
    neighbour's velocity carried by the two-body acceleration (a one-sided difference would be off by
    |a| h / 2, 40 m/s at 10 s).

    (r(t+h) - r(t-h)) / 2h = v + h^2 j / 6 + O(h^4) with j = d3r/dt3, on a two-body orbit
    j = -mu v / r^3 + 3 mu (r . v) r / r^5: 0.15 m/s along track at 10 s spacing in LEO. j is evaluated with
    the uncorrected velocity (its own error is a part in 1e5 of it)."""
    if len(t) < 2:
        return np.zeros_like(r)
    v = np.gradient(r, t, axis=0)
    h2 = np.zeros(len(t))
    h2[1:-1] = (t[2:] - t[1:-1]) * (t[1:-1] - t[:-2])
    n = np.linalg.norm(r, axis=1)[:, None]
    jerk = -GM_WGS84 * v / n**3 + 3.0 * GM_WGS84 * np.einsum("ni,ni->n", r, v)[:, None] * r / n**5
    v = v - h2[:, None] * jerk / 6.0
    if len(t) > 2:
        accel = -GM_WGS84 * r / n**3
        v[0] = v[1] - 0.5 * (accel[0] + accel[1]) * (t[1] - t[0])
        v[-1] = v[-2] + 0.5 * (accel[-1] + accel[-2]) * (t[-1] - t[-2])
    return v


def centre_of_mass_from_antenna(prepared: PreparedCode, epochs: np.ndarray, r_ant: np.ndarray):
    """Centre-of-mass positions and velocities (E,3) from antenna positions at ``epochs`` (two passes: the
    attitude needs the velocity, the velocity the positions; velocities by :func:`central_velocity`)."""
    v = central_velocity(epochs, r_ant)
    r = r_ant - prepared.antenna_offset_eci(r_ant, v)
    return r, central_velocity(epochs, r)


def initial_orbit(prepared: PreparedCode) -> tuple[int, np.ndarray, np.ndarray]:
    """(epoch index, r, v): the centre-of-mass state at the second of the first three consecutive epochs with
    a single-point solution, its velocity the central difference of its neighbours (about 0.1 m/s with
    metre-level single-point noise at 10 s spacing; a one-sided difference would be off by |a| h / 2,
    40 m/s)."""
    spp = prepared.spp
    good = np.flatnonzero(spp.valid)
    for k in range(len(good) - 2):
        if good[k + 2] - good[k] == 2:
            idx = good[k:k + 3]
            r, v = centre_of_mass_from_antenna(prepared, spp.epochs[idx], spp.r_ant[idx])
            return int(idx[1]), r[1], v[1]
    raise FgnavInputError("free-fall estimation: no three consecutive epochs with a single-point solution")


def prepare_code(log: RunLog, options: SppOptions | None = None, orbit: OrbitOptions | None = None) -> PreparedCode:
    """Ionosphere-free code rows of ``log``'s ``/obs``, the single-point solutions and their screening.

    ``orbit`` gives the code pair and the receiver's code time-tag offset (``code_time_offset_s``: every code
    row is taken at t + offset, the instant its range was measured)."""
    if log.obs is None:
        raise FgnavInputError(f"{log.path or 'run log'}: no /obs group (GNSS observation records)")
    opt = options or SppOptions()
    t_obs = log.obs.t
    sats = SatelliteModel(log, float(t_obs.min(initial=0.0)), float(t_obs.max(initial=0.0)))
    orbit = orbit or OrbitOptions()
    rows = iono_free_code(log.obs, sats.p1c1_for(log.obs.prn), orbit.code_pair)
    if orbit.code_time_offset_s:
        rows = replace(rows, t=rows.t + orbit.code_time_offset_s, epochs=rows.epochs + orbit.code_time_offset_s)
    spp = solve_spp(rows, sats, opt)
    prepared = PreparedCode(
        t=rows.t, epoch=rows.epoch, epochs=rows.epochs, prn=rows.prn, code=rows.code, y=np.empty(len(rows)),
        sat_pos=np.empty((len(rows), 3)), sigma=spp.sigma, elevation=spp.elevation,
        screened=spp.status == MeasStatus.GATED, spp=spp, satellites=sats,
        antenna_offset_b=np.asarray(log.obs.spec.antenna_offset_b, dtype=float),
        attitude_model=log.obs.spec.attitude_model, options=opt, interval_s=float(log.obs.spec.interval_s))
    prepared._set_rows(spp.sats, spp.r_ant[rows.epoch])
    return prepared
