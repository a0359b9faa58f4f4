"""The estimators' one-BLAS-thread context (fgnav.threads)."""

from threadpoolctl import threadpool_info

from fgnav.threads import one_blas_thread


def _blas_threads() -> list[int]:
    return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]


def test_one_blas_thread_inside_and_the_previous_count_after():
    before = _blas_threads()
    assert before  # numpy's BLAS is loaded
    with one_blas_thread():
        assert _blas_threads() == [1] * len(before)
        with one_blas_thread():  # nested, as the fixed-lag read-out inside an estimator run
            assert _blas_threads() == [1] * len(before)
        assert _blas_threads() == [1] * len(before)
    assert _blas_threads() == before
