"""Bad input, table-driven: every case exits 1 with one ``Error:`` line and loses nothing.

For each case the output directory is filled beforehand with files a previous good run
would have left (and the inputs are copied there too); afterwards every file must be
byte-identical, nothing new may appear (no output, no temporary, no directory), and the
message must name what is wrong in the user's terms.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest
import rasterio
from click.testing import CliRunner
from conftest import SAMPLES
from rasterio.transform import from_origin
from uavnav.cli.main import cli

S = "--start=-122.2808,37.3215"
G = "--goal=-122.2797,37.3210"


def invoke(args):
    return CliRunner().invoke(cli, [str(a) for a in args])


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Inputs of every command: the samples, a route and a small risk map made from them."""
    if not (SAMPLES / "flight.mcap").exists():
        pytest.skip("samples/ not generated")
    d = tmp_path_factory.mktemp("world")
    for name in ("dem.tif", "flight.mcap"):
        shutil.copy(SAMPLES / name, d / name)
    r = invoke(["plan-global", d / "dem.tif", S, G, "--agl", "25", "-o", d / "route.geojson"])
    assert r.exit_code == 0, r.output
    r = invoke(["build-riskmap", d / "flight.mcap", "--route", d / "route.geojson", "--dem", d / "dem.tif",
                "--geoid-offset", "-32", "--max-frames", "12", "-o", d / "map"])
    assert r.exit_code == 0, r.output
    with rasterio.open(d / "dem.tif") as src:
        profile, z = src.profile, src.read(1)
    t = src.transform
    # rasters that are not elevations, or not as stated
    _write(d / "rgba.tif", np.stack([(z % 255).astype(np.uint8)] * 4), t, profile["crs"], photometric="RGB",
           dtype="uint8")
    _write(d / "bands.tif", np.stack([z, z, z]).astype(np.float32), t, profile["crs"])
    _write(d / "palette.tif", (z % 200).astype(np.uint8)[None], t, profile["crs"], dtype="uint8",
           palette=True)
    _write(d / "huge.tif", (z * 1000).astype(np.float32)[None], t, profile["crs"])
    _write(d / "lonlat_nocrs.tif", z[None].astype(np.float32), from_origin(-122.29, 37.33, 1e-4, 1e-4), None)
    (d / "garbage.tif").write_text("not a raster")
    far = from_origin(t.c + 50_000, t.f, t.a, -t.e)
    _write(d / "dem_far.tif", z[None].astype(np.float32), far, profile["crs"])
    return d


def _write(path, bands, transform, crs, dtype="float32", photometric=None, palette=False):
    kw = dict(driver="GTiff", width=bands.shape[2], height=bands.shape[1], count=bands.shape[0], dtype=dtype,
              crs=crs, transform=transform)
    if photometric:
        kw["photometric"] = photometric
    with rasterio.open(path, "w", **kw) as dst:
        dst.write(bands)
        if palette:
            dst.write_colormap(1, {i: (i, 255 - i, 0, 255) for i in range(256)})
    return path


def _snapshot(root: Path) -> dict:
    return {p.relative_to(root): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(root.rglob("*"))}


def _cases(w: Path, out: Path) -> dict:
    pg = ["plan-global", w / "dem.tif", S, G, "-o", out / "route.geojson", "--qgc-plan", out / "route.plan"]
    br = ["build-riskmap", w / "flight.mcap", "--route", w / "route.geojson", "--dem", w / "dem.tif",
          "--geoid-offset", "-32", "--max-frames", "3", "-o", out]
    pl = ["plan-local", w / "map" / "riskmap.tif", "--route", w / "route.geojson",
          "-o", out / "local.geojson", "--csv", out / "local.csv"]
    blocker = w / "garbage.tif"  # a file where a directory is expected
    return {
        # plan-global: rasters that are not what they claim
        "pg photo": (["plan-global", w / "rgba.tif", S, G, "-o", out / "route.geojson"], "--band"),
        "pg several bands": (["plan-global", w / "bands.tif", S, G, "-o", out / "route.geojson"], "--band"),
        "pg palette": (["plan-global", w / "palette.tif", S, G, "-o", out / "route.geojson"], "palette"),
        "pg implausible heights": (["plan-global", w / "huge.tif", S, G, "-o", out / "route.geojson"],
                                   "--z-units"),
        "pg lon/lat without crs": (["plan-global", w / "lonlat_nocrs.tif", S, G, "-o", out / "route.geojson"],
                                   "--assume-crs: "),
        "pg garbage": (["plan-global", w / "garbage.tif", S, G, "-o", out / "route.geojson"], "cannot read"),
        "pg missing": (["plan-global", w / "nope.tif", S, G, "-o", out / "route.geojson"], "not found"),
        "pg bad band": ([*pg, "--band", "3"], "band"),
        "pg output is the input": (["plan-global", out / "dem.tif", S, G, "-o", out / "dem.tif"],
                                   "overwrite the input"),
        "pg start outside": (["plan-global", w / "dem.tif", "--start=-122.9,37.0", G,
                              "-o", out / "r.geojson"], "lon -122.28"),
        "pg bad weights": ([*pg, "--weights", "1,nan,1"], "--weights"),
        "pg text weights": ([*pg, "--weights", "a,b,c"], "--weights"),
        "pg late failure": ([*pg, "--png", blocker / "r.png"], "garbage.tif"),
        "pg unknown option": ([*pg, "--frobnicate"], "--frobnicate"),
        "pg missing option": (["plan-global", w / "dem.tif", S, "-o", out / "route.geojson"], "--goal"),
        # build-riskmap: settings that make a meaningless map
        "br nan intrinsics": ([*br, "--intrinsics", "nan,nan,nan,nan"], "--intrinsics"),
        "br zero intrinsics": ([*br, "--intrinsics", "0,0,0,0"], "--intrinsics"),
        "br huge focal": ([*br, "--intrinsics", "1e12,1e12,160,120"], "--intrinsics"),
        "br principal point outside": ([*br, "--intrinsics", "250,250,900,120"], "--intrinsics"),
        "br cell too large": ([*br, "--cell", "1e6"], "--cell"),
        "br bounds away": ([*br, "--bounds", "100000,100000,100500,100500"], "--bounds"),
        "br dem off the flight": ([*br[:5], w / "dem_far.tif", *br[6:]], "does not cover the flight"),
        "br output is the input": (["build-riskmap", out / "depth.mcap", "--max-frames", "3", "-o", out],
                                   "overwrite the input"),
        "br late failure": ([*br, "--png", blocker / "x.png"], "garbage.tif"),
        "br not a log": (["build-riskmap", w / "dem.tif", "-o", out], "not an MCAP"),
        # plan-local
        "pl agl zero": ([*pl, "--agl", "0"], "--agl"),
        "pl agl above the map": ([*pl, "--agl", "1e6"], "--agl"),
        "pl output is the input": (["plan-local", out / "riskmap.tif", "--route", w / "route.geojson",
                                    "-o", out / "riskmap.tif"], "overwrite the input"),
        "pl threshold": ([*pl, "--risk-threshold", "2"], "--risk-threshold"),
        "pl late failure": ([*pl, "--png", blocker / "x.png"], "garbage.tif"),
        # simulate
        "sim geographic crs": (["simulate", "-o", out, "--crs", "EPSG:4326", "--terrain-only"], "geographic"),
        "sim name leaves outdir": (["simulate", "-o", out, "--name", "../x", "--terrain-only"], "--name"),
    }


CASES = list(_cases(Path("W"), Path("O")))
#: cases that fail only once the work has begun (notes on stderr before the error are fine)
LATE = {"br nan intrinsics", "br zero intrinsics", "br huge focal", "br principal point outside",
        "br cell too large", "br bounds away", "br dem off the flight", "br output is the input",
        "br late failure", "pl agl zero", "pl agl above the map", "pl late failure"}


@pytest.mark.parametrize("name", CASES)
def test_bad_input_is_one_line_exit_1_and_loses_nothing(world, tmp_path, name):
    out = tmp_path / "out"
    out.mkdir()
    # what earlier good runs left there (and inputs the command is pointed at)
    shutil.copy(world / "route.geojson", out / "route.geojson")
    shutil.copy(world / "dem.tif", out / "dem.tif")
    for f in (world / "map").iterdir():
        shutil.copy(f, out / f.name)
    shutil.copy(world / "flight.mcap", out / "depth.mcap")  # a log where the command would write
    (out / "local.geojson").write_text('{"old": true}')
    args, needle = _cases(world, out)[name]
    before = _snapshot(tmp_path)
    before_world = _snapshot(world)
    res = invoke(args)
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 1, (name, res.exit_code, res.output)
    # one Error: line, the last; only a failure after work has begun may follow progress notes
    errors = [ln for ln in lines if ln.startswith("Error: ")]
    assert len(errors) == 1 and lines[-1] == errors[0], (name, res.stderr)
    assert len(lines) == 1 or name in LATE, (name, res.stderr)
    msg = errors[0]
    assert needle.lower() in msg.lower(), (name, msg)
    assert "Traceback" not in res.output and "np.float64" not in msg, (name, msg)
    assert ".tmp" not in msg, (name, msg)  # the user's path, never a temporary's
    assert _snapshot(tmp_path) == before, name  # nothing new, nothing changed
    assert _snapshot(world) == before_world, name
