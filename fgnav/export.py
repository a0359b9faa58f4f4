"""``fgnav export``: an estimate file as text for other tools.

``csv``: one header line, then per epoch ``t`` (s since the estimate's epoch_gps_s), position ``x, y, z``
(m, J2000), velocity ``vx, vy, vz`` (m/s), attitude ``qw, qx, qy, qz`` (q_ib, body -> J2000, Hamilton) and
the 1-sigma ``sigma_x .. sigma_z`` (m), ``sigma_vx .. sigma_vz`` (m/s), ``sigma_roll .. sigma_yaw`` (rad,
body frame). ``tum``: the TUM RGB-D trajectory format ``t x y z qx qy qz qw`` (space separated, scalar
last; Sturm et al. 2012), with the epoch in a leading ``#`` comment.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from fgnav.atomic import write_text_atomic
from fgnav.estimate import read_estimate

FORMATS = ("csv", "tum")

CSV_COLUMNS = ("t", "x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "sigma_x", "sigma_y", "sigma_z",
               "sigma_vx", "sigma_vy", "sigma_vz", "sigma_roll", "sigma_pitch", "sigma_yaw")


def export_estimate(estimate_path: str | os.PathLike, out_path: str | os.PathLike, fmt: str) -> Path:
    """Write the estimate at ``estimate_path`` as ``fmt`` (csv | tum) to ``out_path`` atomically."""
    est = read_estimate(estimate_path, load_cov=False)
    buf = io.StringIO()
    if fmt == "csv":
        table = np.column_stack([est.t, est.r_eci, est.v_eci, est.q_ib, est.sigma_r, est.sigma_v, est.sigma_att])
        np.savetxt(buf, table, fmt="%.17g", delimiter=",", header=",".join(CSV_COLUMNS), comments="")
    elif fmt == "tum":
        table = np.column_stack([est.t, est.r_eci, est.q_ib[:, 1:], est.q_ib[:, :1]])
        header = (f"{est.method} from {estimate_path}: t [s since GPS second {est.epoch_gps_s}] "
                  "x y z [m, J2000] qx qy qz qw [body -> J2000]")
        np.savetxt(buf, table, fmt="%.17g", delimiter=" ", header=header)
    else:
        raise ValueError(f"export format {fmt!r}: expected one of {', '.join(FORMATS)}")
    return write_text_atomic(out_path, buf.getvalue())
