"""`fgnav compare` over both paper modes: one folder per mode, an index page and a combined metrics file."""

import json
from pathlib import Path

from fgnav.cli import main

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def _cut(tmp_path: Path, name: str, duration: float, outage: tuple[float, float] | None) -> Path:
    head, _, _ = (SCENARIOS / f"{name}.toml").read_text().partition("# Table 2")
    text = head.replace("duration_s = 6000.0", f"duration_s = {duration}")
    if outage:
        text += f'\n[[outage]]\nstart_s = {outage[0]}\nend_s = {outage[1]}\nsensors = ["gnss", "star_tracker"]\n'
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def test_compare_both_modes_writes_index_and_combined_metrics(tmp_path):
    cont = _cut(tmp_path, "lu2011_continuous", 120.0, None)
    outage = _cut(tmp_path, "lu2011_outage", 120.0, (40.0, 80.0))
    out = tmp_path / "out"
    assert main(["compare", str(cont), str(outage), "--methods", "ekf", "-o", str(out), "-q"]) == 0
    for name in ("lu2011_continuous", "lu2011_outage"):
        assert (out / name / "report.html").is_file()
        assert (out / name / "metrics.json").is_file()
    combined = json.loads((out / "metrics.json").read_text())
    assert set(combined["modes"]) == {"lu2011_continuous", "lu2011_outage"}
    per_mode = json.loads((out / "lu2011_outage" / "metrics.json").read_text())
    assert combined["modes"]["lu2011_outage"]["methods"]["ekf"] == per_mode["methods"]["ekf"]
    # the outage shows up only in the outage mode
    assert combined["modes"]["lu2011_outage"]["methods"]["ekf"]["outage"]
    page = (out / "index.html").read_text()
    assert "lu2011_continuous/report.html" in page and "lu2011_outage/report.html" in page
    assert "<table>" in page and ">ekf<" in page


def test_star_vector_coupling_compared_with_quaternion_coupling_in_one_report(tmp_path):
    head, _, _ = (SCENARIOS / "lu2011_star_image.toml").read_text().partition("# Table 2")
    sc = tmp_path / "img.toml"
    sc.write_text(head.replace("duration_s = 6000.0", "duration_s = 60.0"))
    out = tmp_path / "out"
    methods = "ekf,ekf-starvec,batch,batch-starvec"
    assert main(["compare", str(sc), "--methods", methods, "-o", str(out), "-q"]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert set(doc["methods"]) == set(methods.split(","))
    att = {m: doc["methods"][m]["all"]["att_rms_rad"][3] for m in doc["methods"]}
    # a frame's stars carry the information of its solved quaternion with its covariance: same accuracy
    assert abs(att["batch-starvec"] - att["batch"]) < 0.2 * att["batch"], att
    assert abs(att["ekf-starvec"] - att["ekf"]) < 0.2 * att["ekf"], att
    page = (out / "report.html").read_text()
    assert "batch-starvec" in page and "ekf-starvec" in page
