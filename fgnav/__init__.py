"""fgnav: spacecraft GPS/SINS/CNS integrated navigation in the J2000 inertial frame.

A truth simulator writes a run log; a reference error-state EKF (``fgnav.baselines.ekf``) and a GTSAM
factor-graph smoother (``fgnav.smoother``) read it and write estimate files; ``fgnav.evaluate``
compares estimates against truth from the files. ``fgnav.methods`` is the registry of methods,
``fgnav.navconfig`` their configuration files, ``fgnav.pipeline`` the simulate -> estimate -> evaluate run.
"""

__version__ = "0.1.0"
