"""The ``spp`` method: what the receiver alone gives, epoch by epoch, in the common estimate layout.

Positions are the single-point antenna solutions moved to the centre of mass by the nominal attitude;
velocities and clock drifts are central differences of consecutive solutions (no dynamics), and their
covariance the matching combination (P_{k+1} + P_{k-1}) / (t_{k+1} - t_{k-1})^2 of the independent
epoch covariances. Epochs without a solution (fewer than four satellites) are left out.
"""

from __future__ import annotations

import os

import numpy as np

from fgnav.estimate import Estimate, MeasStatus
from fgnav.gnssobs.options import OrbitOptions
from fgnav.gnssobs.output import orbit_estimate
from fgnav.gnssobs.prepared import centre_of_mass_from_antenna, prepare_code
from fgnav.gnssobs.spp import SppOptions
from fgnav.runlog import RunLog, read_runlog


def run_spp(log_or_path: RunLog | str | os.PathLike, options: SppOptions | None = None,
            orbit: OrbitOptions | None = None) -> dict[str, Estimate]:
    """Single-point solutions of a log with ``/obs``: {"spp": Estimate} (``orbit``: code pair and time offset)."""
    log = log_or_path if isinstance(log_or_path, RunLog) else read_runlog(log_or_path, load_truth=False)
    prepared = prepare_code(log, options, orbit)
    spp = prepared.spp
    ok = spp.valid
    t = spp.epochs[ok]
    r, v = centre_of_mass_from_antenna(prepared, t, spp.r_ant[ok])
    cov = np.full((len(t), 6, 6), np.nan)
    cov[:, :3, :3] = spp.cov[ok, :3, :3]
    if len(t) > 2:
        span = (t[2:] - t[:-2])[:, None, None]
        cov[1:-1, 3:, 3:] = (spp.cov[ok][2:, :3, :3] + spp.cov[ok][:-2, :3, :3]) / span**2
    clock = spp.clock[ok]
    drift = np.gradient(clock, t) if len(t) > 1 else np.zeros_like(clock)
    weight = (spp.status == MeasStatus.USED).astype(float)
    est = orbit_estimate("spp", log.epoch_gps_s, prepared, t, r, v, cov, clock, drift,
                         {"status": spp.status, "residual": spp.residual, "weight": weight},
                         attrs={"arcs_excluded": len(spp.arcs_excluded)})
    return {"spp": est}
