"""The HTML report is self-contained, carries the summary table, renders in a real browser; the rerun recording
holds the truth, every estimate, its errors and its monitors (read back with the rerun CLI of rerun-sdk)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_evaluate_metrics import make_estimate, make_runlog

from fgnav.estimate import read_estimate, write_estimate
from fgnav.evaluate.report import report_from_files
from fgnav.evaluate.view import write_recording

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    log = make_runlog(d / "run.h5", t_end=1200.0, truth_dt=0.5)
    rng = np.random.default_rng(2)
    paths = []
    for name, scale in (("ekf", 2.0), ("batch", 0.5)):
        p = d / f"est_{name}.h5"
        make_estimate(p, log, dr=rng.normal(0, scale, (1201, 3)), dv=rng.normal(0, 0.01, (1201, 3)),
                      dtheta=rng.normal(0, 1e-5, (1201, 3)), sigma_r=scale, method=name)
        est = read_estimate(p)
        n = est.t.size
        est.monitor = {"t": est.t, "n_gnss_used": np.full(n, 6), "n_gnss_rejected": np.zeros(n, int),
                       "star_used": np.ones(n, int), "cov_min_eig": np.full(n, 1e-12),
                       "cov_asymmetry": np.zeros(n), "cov_condition": np.full(n, 1e9),
                       "meas_t": np.repeat(est.t, 2), "meas_prn": np.tile([1, 2], n), "meas_kind": np.zeros(2 * n, int),
                       "meas_status": np.zeros(2 * n, int), "meas_nis": rng.chisquare(1, 2 * n),
                       "meas_residual": rng.normal(0, 15, 2 * n)}
        write_estimate(p, est)
        paths.append(p)
    return d, log, paths


def test_report_is_self_contained_with_summary_table(files):
    d, log, paths = files
    out = report_from_files(d / "report.html", d / "run.h5", paths)
    text = out.read_text()
    assert 'id="summary-table"' in text
    for name in ("ekf", "batch"):
        assert f"<th>{name}</th>" in text
    assert "PASS" in text  # ekf per-axis max about 7 m < 10 m in this synthetic case
    external = re.findall(r"""(?:src|href)\s*=\s*["']?(?!data:|#)([^"'\s>]+)""", text)
    assert external == [], f"report refers to external resources: {external[:5]}"
    assert "<script" not in text.lower() and "@import" not in text and "url(" not in text
    assert text.count("data:image/png;base64,") >= 6, "orbit, 3 error figures, monitors, subsystems"


def test_report_renders_in_headless_chromium(files, tmp_path):
    sys.path.insert(0, str(ROOT / "tools"))
    from render_report import find_chromium, render

    if find_chromium() is None:
        pytest.skip("chromium not installed")
    d, log, paths = files
    html = d / "report.html"
    if not html.exists():
        report_from_files(html, d / "run.h5", paths)
    try:
        png = render(html, tmp_path / "shot.png", width=1200, height=2400, timeout_s=60)
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
        pytest.fail(f"chromium could not render the report: {exc}")
    from PIL import Image

    im = np.asarray(Image.open(png).convert("L"), dtype=float)
    assert im.shape == (2400, 1200)
    # a blank page is a uniform white; the report has text, tables and plots
    assert im.std() > 20, f"screenshot looks blank (pixel std {im.std():.1f})"


def test_recording_written_with_rrd_header(files, tmp_path):
    d, log, paths = files
    out = write_recording(d / "run.h5", paths, tmp_path / "rec.rrd")
    data = out.read_bytes()
    assert data[:4] == b"RRF2", data[:8]
    assert 10_000 < len(data) < 5_000_000, f"recording size {len(data)} bytes"
    assert not list(tmp_path.glob(".rec.rrd.*")), "temporary file left behind"


_CHUNK = re.compile(r"^Chunk\(\S+\) with (\d+) rows \(.*\) - (\S+) - data columns: \[(.*)\]$")


def rrd_contents(path: Path) -> dict[str, tuple[int, set[str]]]:
    """Entity path -> (rows summed over its chunks, component columns), as ``rerun rrd print`` (the CLI that
    ships with rerun-sdk) reads the file back."""
    done = subprocess.run([sys.executable, "-m", "rerun", "rrd", "print", str(path)], capture_output=True,
                          text=True, timeout=120, check=False)
    assert done.returncode == 0, f"rerun rrd print failed: {done.stderr[-500:]}"
    out: dict[str, tuple[int, set[str]]] = {}
    for line in done.stdout.splitlines():
        m = _CHUNK.match(line.strip())
        if m:
            rows, cols = out.get(m.group(2), (0, set()))
            out[m.group(2)] = (rows + int(m.group(1)), cols | set(m.group(3).split()))
    return out


def test_recording_holds_truth_estimates_errors_and_monitors(files, tmp_path):
    """1200 s run, estimates at 1 Hz: the scene is sampled at 1 Hz (1201 truth and estimate positions, one
    static style row each), the error and monitor series at 0.2 Hz (241 samples over 0..1200 s, plus the style
row of each series)."""
    d, log, paths = files
    rec = rrd_contents(write_recording(d / "run.h5", paths, tmp_path / "rec.rrd", rate_hz=1.0, series_rate_hz=0.2))
    scene, series = 1201, 241
    rows, cols = rec.get("/world/truth/spacecraft", (0, set()))
    assert rows == scene + 1 and "Points3D:positions" in cols, ("/world/truth/spacecraft", rows, cols)
    rows, cols = rec.get("/world/body", (0, set()))
    assert rows == scene and {"Transform3D:quaternion", "Transform3D:translation"} <= cols, ("/world/body", rows)
    for method in ("ekf", "batch"):
        rows, cols = rec.get(f"/world/estimates/{method}/position", (0, set()))
        assert rows == scene + 1 and "Points3D:positions" in cols, (method, rows, cols)
        for entity in [f"/errors/{method}/{k}" for k in ("pos", "vel", "att")] + [
                f"/monitor/{method}/{k}" for k in ("sensors", "cov_min_eig", "cov_condition", "cov_asymmetry",
                                                   "pseudorange_nis_mean")]:
            rows, cols = rec.get(entity, (0, set()))
            assert rows == series + 1 and "Scalars:scalars" in cols, (entity, rows, cols, sorted(rec))


def test_live_logger_saves_a_stream(files, tmp_path):
    from fgnav.evaluate.view import live_logger

    d, log, paths = files
    lg = live_logger(d / "run.h5", method="ekf", spawn=False, save_path=tmp_path / "live.rrd")
    tr = log.truth
    for k in range(0, 200, 2):
        lg.log_state(float(tr.t[k]), tr.r_eci[k] + 1.0, tr.v_eci[k], tr.q_ib[k], sigma_r=np.ones(3))
        lg.log_monitor(float(tr.t[k]), n_gnss_used=7, n_gnss_rejected=1, nis=np.array([0.5, 1.5]))
    lg.close()
    assert (tmp_path / "live.rrd").read_bytes()[:4] == b"RRF2"


def test_render_tool_skips_cleanly_without_chromium(monkeypatch):
    sys.path.insert(0, str(ROOT / "tools"))
    import render_report

    monkeypatch.setattr(shutil, "which", lambda name: None)
    monkeypatch.setattr(render_report, "Path", lambda p: Path("/nonexistent/" + str(p).lstrip("/")))
    assert render_report.find_chromium() is None


def test_recording_with_satellites_and_lines_of_sight(files, tmp_path):
    from fgnav.runlog import read_runlog, write_runlog

    d, log, paths = files
    full = read_runlog(d / "run.h5")
    g = full.gnss
    rng = np.random.default_rng(0)
    u = rng.normal(size=(g.t.size, 3))
    g.sat_pos_eci = 26.56e6 * u / np.linalg.norm(u, axis=1, keepdims=True)
    write_runlog(tmp_path / "run_sats.h5", full)
    without = write_recording(d / "run.h5", paths, tmp_path / "a.rrd").stat().st_size
    with_sats = write_recording(tmp_path / "run_sats.h5", paths, tmp_path / "b.rrd").stat().st_size
    # ~900 epochs x 6 satellites at 1 Hz: positions, labels and two-point lines add well over 100 kB
    assert with_sats - without > 100_000, (without, with_sats)
