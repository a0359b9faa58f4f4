"""GTSAM factor-graph smoother in J2000: batch (LM), iSAM2 and fixed lag.

``run_batch(log_or_path, options) -> {"batch": Estimate}``,
``run_isam2(log_or_path, options, isam2) -> {"isam2": ..., "isam2-online": ...}``,
``run_fixedlag(log_or_path, options, fixedlag) -> {"fixedlag": ...}``.
Options: :class:`SmootherOptions` (every smoother), :class:`Isam2Options`, :class:`FixedLagOptions`.
Parts: ``association`` (measurements at keyframes, frozen arrays) -> ``graph.Problem`` (factor builders,
with ``measurement_factors`` and ``factors``) -> ``batch`` / ``incremental`` (solvers) -> ``output`` and
``monitor`` (estimate records); ``state`` converts the keyframe state to and from ``gtsam.Values``.
"""

from fgnav.smoother.batch import run_batch
from fgnav.smoother.incremental import run_fixedlag, run_isam2
from fgnav.smoother.options import FixedLagOptions, Isam2Options, SmootherOptions, options_from_kwargs

__all__ = ["run_batch", "run_isam2", "run_fixedlag", "SmootherOptions", "Isam2Options", "FixedLagOptions",
           "options_from_kwargs"]
