"""GNSS observations prepared for the estimators: from a run log's observation records to code rows.

- :mod:`fgnav.gnssobs.code`: ionosphere-free code rows from ``/obs`` (P1/P2, or C1/P2 with the P1-C1 biases).
- :mod:`fgnav.gnssobs.weights`: elevation-dependent code sigma.
- :mod:`fgnav.gnssobs.satellites`: the satellite side of the precise code model for one run log (orbits and
  clocks, antenna offsets, Earth orientation) evaluated at the receiver's antenna.
- :mod:`fgnav.gnssobs.spp`: epoch-wise least squares with fault detection and exclusion, and arc screening.
- :mod:`fgnav.gnssobs.prepared`: the rows every free-fall estimator uses (corrected range, satellite
  phase-centre position, sigma, screening status).

This layer reads the file formats and the shared models; the estimators (the reference filter and the
smoother) read it.
"""
