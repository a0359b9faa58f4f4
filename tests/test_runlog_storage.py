"""Run-log storage: chunked by time and compressed losslessly, quantised accelerometer counts, time-window reads
that read only their window, and a truth written at a coarser step than the IMU."""

from pathlib import Path

import h5py
import numpy as np
import pytest

from fgnav.errors import FgnavInputError
from fgnav.h5io import CHUNK_BYTES, storage_options, time_rows, write_counts, write_dataset
from fgnav.runlog import log_span, read_runlog
from fgnav.sim import simulate_to_file
from tests.scenario_cuts import cut_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def _scenario(tmp_path: Path, duration: float, truth_step_s: float | None = None) -> Path:
    extra = {} if truth_step_s is None else {"run.truth_step_s": truth_step_s}
    return cut_scenario(tmp_path, "lu2011_outage", duration, [(duration / 3, duration / 2)],
                        file_name=f"s{int(duration)}_{truth_step_s}.toml", overrides=extra)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("storage")
    full = tmp / "full.h5"
    coarse = tmp / "coarse.h5"
    simulate_to_file(_scenario(tmp, 300.0), full)
    simulate_to_file(_scenario(tmp, 300.0, 1.0), coarse)
    return full, coarse


def test_large_columns_are_chunked_by_time_and_compressed_small_ones_are_not(logs):
    with h5py.File(logs[0]) as h5:
        gyro = h5["imu/gyro"]
        assert gyro.chunks is not None and gyro.chunks[1:] == (3,)
        assert gyro.chunks[0] * 3 * 8 <= CHUNK_BYTES
        assert gyro.id.get_create_plist().get_filter(0)[0] == 32001  # Blosc (hdf5plugin)
        assert h5["initial/r_eci"].chunks is None  # small: contiguous
        t = h5["imu/t"]
        assert t.id.get_storage_size() < 0.1 * t.size * 8  # a regular time column all but vanishes
        accel = h5["imu/accel"]
        assert accel.dtype == np.int32 and accel.attrs["lsb"] == pytest.approx(h5["imu"].attrs["accel_resolution"])
        assert accel.id.get_storage_size() < 0.15 * accel.size * 8  # 10 ug counts: a tenth of float64


def test_storage_is_lossless_and_equal_to_the_records_in_memory(tmp_path, logs):
    from fgnav.runlog import write_runlog

    log = read_runlog(logs[0])
    copy = write_runlog(tmp_path / "copy.h5", log)
    again = read_runlog(copy)
    for group in ("imu", "gnss", "star", "truth"):
        a, b = getattr(log, group), getattr(again, group)
        for name in ("t", "gyro", "accel", "prn", "pseudorange", "pseudorange_rate", "sat_pos_eci", "q_ib",
                     "r_eci", "v_eci", "clock_bias"):
            if hasattr(a, name):
                assert np.array_equal(getattr(a, name), getattr(b, name)), (group, name)


def test_counts_are_refused_for_samples_off_the_quantiser_grid(tmp_path):
    with h5py.File(tmp_path / "c.h5", "w") as h5:
        lsb = 9.80665e-5
        exact = lsb * np.round(np.random.default_rng(1).normal(0, 30, (5000, 3)))
        assert write_counts(h5, "exact", exact, lsb, "m/s^2")
        assert not write_counts(h5, "off", exact + 1e-9, lsb, "m/s^2") and "off" not in h5
        assert not write_counts(h5, "zero", exact, 0.0, "m/s^2")
        write_dataset(h5, "plain", exact, "m/s^2")  # estimates and tables: not compressed unless asked
        assert h5["plain"].chunks is None
    from fgnav.h5io import read_array

    with h5py.File(tmp_path / "c.h5") as h5:
        assert np.array_equal(read_array(tmp_path, h5, "exact"), exact)


def test_time_rows_bisect_the_file_column(tmp_path):
    t = np.arange(100_001) / 100.0
    with h5py.File(tmp_path / "t.h5", "w") as h5:
        h5.create_dataset("t", data=t, **storage_options(t))
    with h5py.File(tmp_path / "t.h5") as h5:
        ds = h5["t"]
        for t0, t1 in ((0.0, 1000.01), (12.345, 12.355), (500.0, 500.0), (-5.0, 0.0), (999.0, 2000.0)):
            rows = time_rows(ds, (t0, t1))
            expect = np.flatnonzero((t >= t0) & (t < t1))
            assert (rows.start, rows.stop) == ((expect[0], expect[-1] + 1) if len(expect) else (rows.start,) * 2)
        assert time_rows(ds, None) == slice(0, len(t))


def test_a_window_read_holds_exactly_the_rows_of_the_window(logs):
    whole = read_runlog(logs[0])
    part = read_runlog(logs[0], window=(120.0, 210.5))
    for group in ("imu", "gnss", "star", "truth"):
        a, b = getattr(whole, group), getattr(part, group)
        inside = (a.t >= 120.0) & (a.t < 210.5)
        assert np.array_equal(a.t[inside], b.t), group
    assert np.array_equal(whole.imu.gyro[(whole.imu.t >= 120.0) & (whole.imu.t < 210.5)], part.imu.gyro)
    assert part.star.t.min() >= 150.0  # the outage 100-150 s holds no frame
    assert part.truth.extra == {} and part.initial.r_eci.shape == (3,)
    assert log_span(logs[0]) == (0.0, 300.0)


def test_a_window_read_reads_only_the_chunks_of_its_window_from_disk(logs, monkeypatch):
    """Bytes read from the file: a 10 s window of the 300 s log against the whole log (both without truth)."""
    import io

    import fgnav.h5io

    counted = [0]

    class CountingFile(io.FileIO):
        def readinto(self, buffer):
            n = super().readinto(buffer)
            counted[0] += n or 0
            return n

    original = h5py.File
    monkeypatch.setattr(fgnav.h5io.h5py, "File", lambda path, mode="r", **kw: original(CountingFile(path), mode))

    def bytes_read(window):
        counted[0] = 0
        log = read_runlog(logs[0], load_truth=False, window=window)
        return counted[0], log

    whole, _ = bytes_read(None)
    part, log = bytes_read((200.0, 210.0))
    assert len(log.imu.t) == 1000
    # the IMU columns hold 4 chunks each (8192 rows); a 10 s window inside one reads one of them
    assert part < 0.45 * whole, (part, whole)


def test_truth_at_a_coarser_step_is_the_full_truth_at_those_times(logs):
    full, coarse = read_runlog(logs[0]), read_runlog(logs[1])
    assert np.array_equal(coarse.truth.t, np.arange(301.0))
    k = np.searchsorted(full.truth.t, coarse.truth.t)
    for name in ("r_eci", "v_eci", "q_ib", "gyro_bias", "accel_bias", "clock_bias"):
        assert np.array_equal(getattr(full.truth, name)[k], getattr(coarse.truth, name)), name
    assert np.array_equal(full.imu.gyro, coarse.imu.gyro)  # the sensors do not change


def test_a_truth_step_off_the_imu_grid_is_refused(tmp_path):
    with pytest.raises(FgnavInputError, match=r"truth_step_s = 0\.015"):
        simulate_to_file(_scenario(tmp_path, 60.0, 0.015), tmp_path / "x.h5")
    with pytest.raises(FgnavInputError, match=r"must divide \[run\].duration_s"):
        simulate_to_file(_scenario(tmp_path, 60.0, 7.0), tmp_path / "y.h5")


def test_the_day_scenario_is_the_paper_outage_scenario_over_a_day_with_the_truth_every_second():
    from fgnav.config import load_scenario

    day, paper = load_scenario(SCENARIOS / "lu2011_day.toml"), load_scenario(SCENARIOS / "lu2011_outage.toml")
    assert day.run.duration_s == 86400.0 and day.run.truth_step_s == 1.0 and paper.run.truth_step_s == 0.0
    assert day.outage_windows("gnss") == paper.outage_windows("gnss")
    assert (day.imu.rate_hz, tuple(day.orbit.r0_eci)) == (paper.imu.rate_hz, tuple(paper.orbit.r0_eci))
