"""One BLAS thread where a small dense factorisation sits in a loop.

OpenBLAS splits a 220 x 200 QR over its threads, and their hand-offs cost more than the work: on this 2-core
machine, quiet, the fixed-lag block marginals (:mod:`fgnav.smoother.window_marginals`, a QR of that size per
block) took 27 ms with OpenBLAS's two threads and 10 ms with one, and the same QR beside another process
120-330 ms against 1.5 ms. Elsewhere the second thread is left to BLAS: alone on the machine it makes the
GRACE-B orbit iSAM2 6 % faster. Worker processes that already fill the cores get one thread each from their
environment instead (``fgnav.pipeline.WORKER_THREAD_LIMITS``).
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
