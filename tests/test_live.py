"""The online estimators feed a live logger (``fgnav estimate --live``) at run time."""

import pytest
from test_sim import short_scenario

from fgnav.cli import main


class RecordingLogger:
    """Stands in for fgnav.evaluate.view.LiveLogger: records what an estimator sends."""

    def __init__(self) -> None:
        self.states: list[tuple[float, tuple]] = []
        self.closed = False

    def log_state(self, t, r_eci, v_eci=None, q_ib=None, **extra) -> None:
        self.states.append((float(t), tuple(r_eci)))

    def log_monitor(self, t, **values) -> None:
        pass

    def close(self) -> None:
        self.closed = True


@pytest.fixture(scope="module")
def short_log(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("live")
    out = tmp / "run.h5"
    assert main(["simulate", str(short_scenario(tmp, duration=40.0)), "-o", str(out), "-q"]) == 0
    return out


@pytest.mark.parametrize("method", ["ekf", "isam2", "fixedlag"])
def test_online_estimators_stream_every_keyframe_in_time_order(short_log, method):
    from fgnav.methods import run_estimates

    live = RecordingLogger()
    run_estimates(method, short_log, live=live)
    times = [t for t, _ in live.states]
    assert len(times) >= 40, f"{method} sent {len(times)} states for a 40 s run"
    assert times == sorted(times)


def test_live_refused_for_batch_with_a_clear_error(short_log, tmp_path, capsys):
    assert main(["estimate", str(short_log), "--method", "batch", "--live", "-o", str(tmp_path / "b.h5")]) == 2
    assert "--live streams an online estimate" in capsys.readouterr().err
    assert not (tmp_path / "b.h5").exists()


def test_cli_closes_the_live_logger_when_the_estimator_fails(short_log, tmp_path, monkeypatch, capsys):
    import fgnav.evaluate.view
    import fgnav.methods

    live = RecordingLogger()
    monkeypatch.setattr(fgnav.evaluate.view, "live_logger", lambda *a, **k: live)

    def failing(*args, **kwargs):
        raise RuntimeError("estimator failed")

    monkeypatch.setattr(fgnav.methods, "run_estimates", failing)
    with pytest.raises(RuntimeError, match="estimator failed"):
        main(["estimate", str(short_log), "--method", "ekf", "--live", "-o", str(tmp_path / "e.h5")])
    assert live.closed, "the CLI closes the live logger also when the estimator raises"


def test_live_logger_closes_once_when_estimator_and_cli_both_close_it(tmp_path):
    from fgnav.evaluate.view import LiveLogger

    logger = LiveLogger(None, method="ekf", spawn=False, save_path=tmp_path / "live.rrd")
    logger.close()
    logger.close()  # the second close (CLI after the estimator) must not touch the disconnected stream
    assert (tmp_path / "live.rrd").exists()
