"""One BLAS thread for the estimators.

fgnav's linear algebra is on small matrices (the EKF's 17 x 17 covariance, the fixed-lag block's 220 x 200
Jacobian, batched 3 x 3 and 6 x 6 blocks); GTSAM itself is single-threaded. OpenBLAS splits such calls over its
threads, and their hand-offs cost more than the work: on this 2-core machine, quiet, the fixed-lag block
marginals (:mod:`fgnav.smoother.window_marginals`) took 27 ms with OpenBLAS's two threads and 10 ms with one,
and a 220 x 200 QR beside another process 120-330 ms against 1.5 ms. Parallel work goes to processes instead
(``fgnav compare``'s worker pool, the Dask campaigns).
"""

from __future__ import annotations

from threadpoolctl import ThreadpoolController

__all__ = ["one_blas_thread"]

_controller: ThreadpoolController | None = None


def one_blas_thread():
    """A context in which the BLAS libraries loaded in this process run one thread (restored on exit)."""
    global _controller
    if _controller is None:  # lists the loaded libraries once (1.3 ms); a limit then costs 45 us
        _controller = ThreadpoolController()
    return _controller.limit(limits=1, user_api="blas")
