"""Shared test fixtures."""

from pathlib import Path

import pytest
from scenario_cuts import cut_scenario

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The public data folder beside the repository (../shared/data); tests that need it skip without it."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data folder not found at {SHARED_DATA}")
    return SHARED_DATA


#: Length of the shared star-image run: long enough for the EKF's settled window (after 30 s) and for the
#: misidentified-star checks at 60 s and 150 s.
STAR_IMAGE_DURATION_S = 200.0


@pytest.fixture(scope="session")
def star_image_run(tmp_path_factory) -> Path:
    """A 200 s cut of ``scenarios/lu2011_star_image.toml`` (rendered star images, centroids, identification,
    Wahba solution with its covariance) simulated once per session; the run-log path. Tests that corrupt it
    work on a copy."""
    from fgnav.sim import simulate_to_file

    tmp = tmp_path_factory.mktemp("star_image_run")
    scenario = cut_scenario(tmp, "lu2011_star_image", STAR_IMAGE_DURATION_S, file_name="img.toml")
    path, _ = simulate_to_file(scenario, tmp / "run.h5")
    return Path(path)


@pytest.fixture(scope="session")
def outage_cut_300s(tmp_path_factory) -> Path:
    """300 s of the paper's outage scenario with a 60 s outage (100-160 s), simulated once per session; the run-log
    path (read-only: tests that change it work on a copy)."""
    from fgnav.sim import simulate_to_file

    tmp = tmp_path_factory.mktemp("outage_cut_300s")
    path, _ = simulate_to_file(cut_scenario(tmp, "lu2011_outage", 300.0, [(100.0, 160.0)]), tmp / "run.h5")
    return Path(path)
