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
