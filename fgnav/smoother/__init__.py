"""GTSAM factor-graph smoother in J2000: batch (LM), iSAM2 and fixed lag.

``run_batch(path, keyframe_interval_s=1.0, **opts) -> Estimate``,
``run_isam2(path, ...) -> (Estimate final, Estimate online)``, ``run_fixedlag(path, lag_s=60.0, ...) -> Estimate``.
Options: :class:`SmootherOptions` (every smoother), :class:`Isam2Options`, :class:`FixedLagOptions`.
"""

from fgnav.smoother.batch import run_batch
from fgnav.smoother.incremental import run_fixedlag, run_isam2
from fgnav.smoother.options import FixedLagOptions, Isam2Options, SmootherOptions

__all__ = ["run_batch", "run_isam2", "run_fixedlag", "SmootherOptions", "Isam2Options", "FixedLagOptions"]
