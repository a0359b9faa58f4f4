"""One BLAS thread for the strapdown estimators.

Their linear algebra is on small matrices (the EKF's 17 x 17 covariance, the fixed-lag block's 220 x 200
Jacobian, batched 3 x 3 and 6 x 6 blocks), and GTSAM itself is single-threaded. OpenBLAS splits such calls over
its threads, whose hand-offs cost more than the work, and its idle thread spins beside the main one. Measured on
this 2-core machine, the 6000 s paper run, twice each way: `fixedlag` 23 and 26 s with one thread against 35 and
29 s with two, `isam2` 25 and 22 s against 26 and 31 s, `batch` 20 and 19 s against 22 and 27 s; the fixed-lag
block marginals (:mod:`fgnav.smoother.window_marginals`) alone 10 ms against 27 ms per block. The free-fall orbit
estimators keep OpenBLAS's threads: alone on the machine the GRACE-B orbit iSAM2 took 99 s with two and 105 s with
one. Worker processes that already fill the cores get one thread each from their environment
(``fgnav.pipeline.WORKER_THREAD_LIMITS``).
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
