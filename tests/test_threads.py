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


def test_strapdown_runs_get_one_blas_thread_and_free_fall_runs_keep_theirs(tmp_path, monkeypatch):
    """``run_estimates`` limits BLAS to one thread around a strapdown log's run, not around a free-fall one's."""
    import dataclasses

    import h5py

    import fgnav.methods as methods

    seen = []

    def probe(spec, path, config, progress, live):
        seen.append(_blas_threads())
        return {}

    monkeypatch.setitem(methods.REGISTRY, "ekf", dataclasses.replace(methods.REGISTRY["ekf"], runner=probe))
    strapdown, free_fall = tmp_path / "imu.h5", tmp_path / "obs.h5"
    with h5py.File(strapdown, "w") as h5:
        h5.create_group("imu")
    with h5py.File(free_fall, "w") as h5:
        h5.create_group("obs")
    with one_blas_thread():
        pass  # the controller exists before the counts are read
    before = _blas_threads()
    methods.run_estimates("ekf", strapdown)
    methods.run_estimates("ekf", free_fall)
    assert seen == [[1] * len(before), before]
