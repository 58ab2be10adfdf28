"""The vertical datum found without help (issue 14): EGM96 by default, a wrong datum refused.

The samples were simulated with a geoid undulation N = -32 m; EGM96 gives -32.66 m there.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
import rasterio
from click.testing import CliRunner
from uavnav.cli.main import cli


def run(*args):
    return CliRunner().invoke(cli, ["build-riskmap", *map(str, args)])


def _final_up(output: str) -> float:
    m = re.search(r"final position correction E \S+ N \S+ U ([+-][\d.]+) m", output)
    assert m, output
    return float(m.group(1))


def test_without_geoid_offset_egm96_is_used_and_the_terrain_fix_absorbs_its_error(samples, tmp_path):
    base = [samples / "flight.mcap", "--dem", samples / "dem.tif"]
    given = run(*base, "-o", tmp_path / "given", "--geoid-offset", "-32")
    auto = run(*base, "-o", tmp_path / "auto")
    assert given.exit_code == 0 and auto.exit_code == 0, auto.output
    m = re.search(r"geoid undulation N = (-?[\d.]+) m from EGM96", auto.output)
    assert m and float(m.group(1)) == pytest.approx(-32.66, abs=0.05)
    # z = h - N: EGM96's N puts every pose 0.66 m higher; the DEM registration takes it out
    n_auto = float(m.group(1))
    up_given, up_auto = _final_up(given.output), _final_up(auto.output)
    assert (up_auto - n_auto) - (up_given + 32.0) == pytest.approx(0.0, abs=0.15)
    assert (tmp_path / "auto" / "riskmap.tif").exists()


def test_a_flight_below_the_dem_is_refused_with_the_offset_to_fix(samples, tmp_path):
    dem = tmp_path / "dem_plus40.tif"
    with rasterio.open(samples / "dem.tif") as src:
        profile, z = src.profile, src.read(1)
    with rasterio.open(dem, "w", **profile) as dst:
        dst.write(np.where(z > -9000, z + 40.0, z), 1)  # the terrain 40 m higher: a datum error
    out = tmp_path / "o"
    res = run(samples / "flight.mcap", "--dem", dem, "-o", out, "--geoid-offset", "-32")
    assert res.exit_code == 1
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: --geoid-offset:"), res.output
    assert "below the DEM's terrain" in lines[0] and "vertical datum is wrong" in lines[0]
    n_max = float(re.search(r"an N of at most (-?[\d.]+) m", lines[0]).group(1))
    # the true N here is -72 m; the vehicle flew 25-28 m above the ground, so the bound is about -47 m
    assert -72 < n_max and n_max == pytest.approx(-32 - 40 + 25, abs=4)
    assert not out.exists()
