"""A fixed-lag window on ISAM2 whose elimination follows the keyframes' order.

GTSAM's ``IncrementalFixedLagSmoother`` lets each ISAM2 update order the variables it re-eliminates freely (the
new factors' variables last, COLAMD among them). When variables are due to leave the window, it re-orders every
re-eliminated variable with the leaving ones first, so that they become leaves of the Bayes tree. Then it
marginalises them.

For a chain of keyframes there is an order that needs neither step: **retirement**. Each variable goes by the
last keyframe whose factors reach it. Here, the IMU and process factors reach the velocity, bias and clock
one keyframe on; the three-keyframe gravity tie reaches the pose and the gravity variable two keyframes on.
With every re-eliminated variable in that order, the Bayes tree stays a path in time order:

- an update re-eliminates only the top cliques, those holding the variables the new keyframe's factors reach
  (16 variables with the new ones on the paper run, against 19 under free ordering);
- the oldest variables are always leaves, so they leave the window through ``ISAM2.marginalizeLeaves`` at once
  (the same Schur complement GTSAM's smoother forms, without re-ordering the window).

The invariant needs every re-eliminated variable to have a group. An update re-eliminates the cliques of the
variables its factors reach, and the cliques above them. In a time-ordered path those are the top cliques, so
the groups of the newest few keyframes cover them: :meth:`OrderedFixedLag.update` refuses a factor reaching a
variable outside its groups. Relinearisation and factor removal reach deeper, and are not for this window:
the smoothers keep GTSAM's smoother for them. ``marginalizeLeaves`` does not check in GTSAM's release builds
that the variables are leaves; a variable that is not one would silently corrupt the tree.

The timestamps follow GTSAM's rule: after an update, the variables older than the newest timestamp less the lag
leave. The estimates and marginals equal those of GTSAM's smoother to round-off
(``tests/test_ordered_window.py``).
"""

from __future__ import annotations

import gtsam
import numpy as np

__all__ = ["OrderedFixedLag"]


class OrderedFixedLag:
    """ISAM2 over a window of ``lag_s`` seconds of timestamps, re-eliminated in the caller's groups.

    It has the backend interface of the incremental smoothers (``fgnav.smoother.incremental``): ``update``,
    ``estimate``, ``window_estimate``, ``marginal``, ``factors``, ``tree`` and ``solver`` (for single-key reads)."""

    can_restart = False

    def __init__(self, lag_s: float, params: gtsam.ISAM2Params) -> None:
        self.params = params
        self.lag_s = float(lag_s)
        self.isam = gtsam.ISAM2(params)
        self.keys_by_stamp: dict[float, list[int]] = {}  # the window's variables by timestamp
        self.newest_stamp = -np.inf
        self.last_result: gtsam.ISAM2Result | None = None

    @property
    def tree(self) -> gtsam.ISAM2:
        return self.isam

    @property
    def solver(self) -> gtsam.ISAM2:
        return self.isam

    def update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, stamps: dict, remove: list[int],
               groups: dict[int, int] | None = None) -> list[int]:
        """Add ``graph`` and ``values`` (variables timestamped by ``stamps``), re-eliminating in ``groups`` (key ->
        group, 0 first; at most the number of variables re-eliminated, and covering every variable ``graph``
        reaches). Then the variables older than the newest timestamp less the lag leave. Returns the new factors'
        indices."""
        if remove:
            raise ValueError("the ordered fixed-lag window removes no factors (its order holds only for a chain "
                             "that grows at its end)")
        if groups is None:
            raise ValueError("the ordered fixed-lag window needs the elimination groups of the newest keyframes")
        outside = [key for key in graph.keyVector() if key not in groups]
        if outside:
            raise ValueError(f"a new factor reaches {gtsam.DefaultKeyFormatter(outside[0])}, outside the "
                             "elimination groups: the window's order would no longer hold")
        constrained = gtsam.KeyGroupMap()
        for key, group in groups.items():
            constrained.insert2(key, group)
        params = gtsam.ISAM2UpdateParams()
        params.constrainedKeys = constrained
        result = self.last_result = self.isam.update(graph, values, params)
        for key, stamp in stamps.items():
            self.keys_by_stamp.setdefault(stamp, []).append(key)
        self.newest_stamp = max(self.newest_stamp, max(stamps.values(), default=-np.inf))
        leaving = self._stamps_before(self.newest_stamp - self.lag_s)
        if leaving:
            keys = gtsam.KeyList()
            for stamp in leaving:
                for key in self.keys_by_stamp.pop(stamp):
                    keys.push_back(key)
            self.isam.marginalizeLeaves(keys)
        return list(result.getNewFactorsIndices())

    def due_to_leave(self, stamps: dict) -> list[int]:
        """The variables held now that an update adding ``stamps`` will marginalise (GTSAM's rule: timestamp older
        than the newest less the lag), read before it: iSAM2's bounded window keeps their estimates."""
        cut = max(self.newest_stamp, max(stamps.values(), default=-np.inf)) - self.lag_s
        return [key for stamp in self._stamps_before(cut) for key in self.keys_by_stamp[stamp]]

    def _stamps_before(self, cut: float) -> list[float]:
        return sorted(stamp for stamp in self.keys_by_stamp if stamp < cut)

    def extra_iteration(self) -> None:
        self.isam.update()

    def estimate(self) -> gtsam.Values:
        """The window's estimate, back-substituted through all of it."""
        return self.isam.calculateBestEstimate()

    def window_estimate(self) -> gtsam.Values:
        """The estimate of the variables in the window (here: every variable held)."""
        return self.estimate()

    def marginal(self, key: int) -> np.ndarray:
        return self.isam.marginalCovariance(key)

    def factors(self) -> gtsam.NonlinearFactorGraph:
        return self.isam.getFactorsUnsafe()
