"""``fgnav import``: a receiver's RINEX file and its products -> run log; import recipes; bad input refused.

A ground receiver whose epochs are receiver time (GSI station 0759, RINEX 2.10, C1/P2, millisecond clock
steps) checks the receive-time correction: its single-point positions, rotated to ITRF, must sit still at the
station (within the unmodelled troposphere, metres) while its tags are off GPS time by milliseconds
(4.7 ms moves a GPS satellite by 18 m and the station by 2 m in inertial space).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fgnav.cli import main
from fgnav.errors import FgnavInputError
from fgnav.gnss.rinex_obs import read_rinex_obs
from fgnav.gnssobs.prepared import prepare_code
from fgnav.importer import ImportInputs, build_runlog
from fgnav.recipe import read_recipe
from fgnav.runlog import read_runlog

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
GSI = DATA / "gnss" / "ground_obs" / "gsi_0759_2005-04-02"
needs_gsi = pytest.mark.skipif(not (GSI / "07590920.05o").is_file(), reason="shared ground RINEX data absent")


@needs_gsi
def test_receiver_time_tags_are_corrected_and_the_station_stands_still(tmp_path, capsys):
    out = tmp_path / "gsi.h5"
    assert main(["import", str(GSI / "07590920.05o"), "--nav", str(GSI / "07590920.05n"), "-o", str(out)]) == 0
    assert "time tags receiver" in capsys.readouterr().out
    log = read_runlog(out)
    offset = log.obs.t_tag - log.obs.t
    assert log.obs.spec.time_tags == "receiver" and 1e-3 < np.max(np.abs(offset)) < 1e-2
    prepared = prepare_code(log)
    ok = prepared.spp.valid
    assert ok.sum() == 120
    r_itrf = np.einsum("nji,nj->ni", prepared.satellites.earth.r_itrf_to_j2000(prepared.epochs[ok]),
                       prepared.spp.r_ant[ok])
    approx = read_rinex_obs(GSI / "07590920.05o").header["approx_position"]
    spread = np.std(r_itrf, axis=0)
    assert np.all(spread < 5.0), f"single-point positions scatter by {spread} m"
    assert np.linalg.norm(np.mean(r_itrf, axis=0) - approx) < 25.0


@needs_gsi
def test_import_refuses_what_it_cannot_use(tmp_path):
    with pytest.raises(FgnavInputError, match="--sp3 and/or --nav"):
        build_runlog(ImportInputs(obs=str(GSI / "07590920.05o")))
    with pytest.raises(FgnavInputError, match="attitude"):
        build_runlog(ImportInputs(obs=str(GSI / "07590920.05o"), nav=str(GSI / "07590920.05n"), attitude="file"))
    assert main(["import", str(GSI / "07590920.05o"), "--nav", str(tmp_path / "none.n"), "-o",
                 str(tmp_path / "x.h5")]) == 2
    assert main(["import", str(GSI / "07590920.05o"), "--nav", str(GSI / "07590920.05n"), "--antenna-offset",
                 "0,0", "-o", str(tmp_path / "x.h5")]) == 2
    assert not (tmp_path / "x.h5").exists()


def test_recipe_errors_name_the_file_and_key(tmp_path):
    recipe = tmp_path / "r.toml"
    recipe.write_text('[import]\nobs = "missing.rnx"\nsp3 = "missing.sp3"\n')
    with pytest.raises(FgnavInputError, match=r"r.toml: \[import\].obs = 'missing.rnx': file not found"):
        read_recipe(recipe)
    recipe.write_text('[import]\nobs = "a"\nsp3 = "b"\nantena_offset_m = [0, 0, 0]\n')
    with pytest.raises(FgnavInputError, match="antena_offset_m"):
        read_recipe(recipe)
    recipe.write_text('[import]\nsp3 = "b"\n')
    with pytest.raises(FgnavInputError, match="needs obs"):
        read_recipe(recipe)
