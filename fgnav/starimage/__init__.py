"""The star-image pipeline, simulator side: camera renderer, star catalog, centroids, identification,
and the image-based star tracker that feeds the run log. No estimator imports this package: the
estimators read the run log and use :mod:`fgnav.attitude_determination` for the star-direction model.

Modules: ``spec`` (camera and processing parameters), ``catalog`` (Hipparcos-2 in J2000), ``camera``
(optics, rendering, exclusion), ``centroids`` (detection and sub-pixel centroids, OpenCV),
``identification`` (prior-based and lost-in-space identification, attitude of one frame), ``tracker``
(the tracker along a trajectory).
"""
