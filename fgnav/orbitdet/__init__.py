"""Orbit dynamics for free-fall estimation: the force model, the propagation of state and transition
matrices over many intervals at once, and the empirical-acceleration process noise.

- :mod:`fgnav.orbitdet.forces`: :class:`OrbitForceModel` (EGM2008 to degree 90 in ITRF, Sun, Moon, solid
  Earth tides, optional drag and SRP), accelerations and gravity gradients in J2000.
- :mod:`fgnav.orbitdet.propagate`: :func:`propagate_intervals` (state, transition phi, empirical-acceleration
  sensitivity gamma over K intervals in one vectorised pass) and :func:`empirical_process_noise`.
"""
