import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("UAVNAV_SHARED_DATA", ROOT.parent / "shared" / "data"))
SAMPLES = ROOT / "samples"


@pytest.fixture
def shared_data() -> Path:
    """``../shared/data`` (real DEMs and MCAP files); tests skip cleanly without it."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data not present at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture
def samples() -> Path:
    if not (SAMPLES / "flight.mcap").exists():
        pytest.skip("samples/ not generated (run `make samples`)")
    return SAMPLES


#: The real DEMs of ``../shared/data/dem`` with the options a user needs for each (CRS-less rasters
#: need --assume-crs): used by the plan-global tests and the route-safety tests.
REAL_DEMS = [
    ("lahonda/lahonda_srtm3_utm10n_90m.tif", []),
    ("lahonda/lahonda_srtm3_crop_wgs84.tif", []),
    ("lahonda/N37W123.hgt", []),
    ("edge/sanfranciscos.dem", []),
    ("edge/cadastre2.tif", []),
    ("swiss/davosdorf.tif", []),
    ("swiss/sertig_valley.tif", []),
    ("edge/hugo_site.asc", ["--assume-crs", "EPSG:32613"]),
    ("edge/whitebox_DEM.tif", ["--assume-crs", "EPSG:32617"]),
]
