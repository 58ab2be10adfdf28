"""A fleet's logs on one map: the merge is exact (law (4) is additive in log-odds).

Three short simulated flights over the samples' terrain. The fleet map (per-flight increments
on their blocks of the common grid, tree-summed, clamped once) must equal the sequential map
that fuses every frame of every flight into one unclamped map and clamps it once, to float32
rounding, whatever the engine; maps built separately merge on their lattice and refuse another.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import SAMPLES
from uavnav.cli.main import cli

from uavnav.fleet.build import VisionSettings, build_fleet_map, plan_tasks
from uavnav.fleet.increment import UNCLAMPED, clamped_logodds
from uavnav.riskmap.map import RiskMap
from uavnav.riskmap.setup import RiskMapConfig

FLIGHTS = [("-122.2808,37.3215", "-122.2780,37.3200"), ("-122.2790,37.3225", "-122.2770,37.3195"),
           ("-122.2815,37.3200", "-122.2785,37.3220")]


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    if not (SAMPLES / "dem.tif").exists():
        pytest.skip("samples/ not generated")
    d = tmp_path_factory.mktemp("fleet")
    exe = Path(sys.executable).parent / "uavnav"
    out = []
    for n, (s, g) in enumerate(FLIGHTS):
        subprocess.run([str(exe), "simulate", "--seed", str(7 + n), "--dem", str(SAMPLES / "dem.tif"),
                        f"--start={s}", f"--goal={g}", "--max-frames", "12", "-o", str(d / f"f{n}")],
                       check=True, capture_output=True)
        out.append(str(d / f"f{n}" / "flight.mcap"))
    return out


VISION = VisionSettings(dem=str(SAMPLES / "dem.tif"), geoid_offset=-32.0)


def _sequential(logs, config):
    """Every frame of every flight into ONE unclamped map on the common grid, clamped once."""
    from uavnav.fleet.build import _open_setup
    from uavnav.vision.pipeline import DepthPipeline

    common, _ = plan_tasks(logs, config, VISION)
    rm = RiskMap(common.map.spec, common.map.prior, sensor=common.map.sensor, r_clamp=UNCLAMPED)
    for p in logs:
        log, setup = _open_setup(p, VISION, common.map.spec.crs)
        with log:
            pipe = DepthPipeline(log, setup, terrain=setup.terrain, depth_min=VISION.depth_min)
            for df in pipe.frames():
                rm.update(df.depth, df.var, df.K, df.T_map_cam, df.pose_cov)
    l0 = np.log(common.map.prior.astype(np.float64) / (1 - common.map.prior.astype(np.float64)))
    return clamped_logodds(l0, rm.logodds.astype(np.float64) - l0, config.r_clamp), rm


@pytest.mark.parametrize("scheduler", ["sync", "threads"])
def test_the_fleet_map_equals_the_sequential_map(logs, scheduler):
    config = RiskMapConfig()
    fm = build_fleet_map(logs, config, VISION, scheduler=scheduler)
    seq, rm = _sequential(logs, config)
    assert fm.increment.flights == 3 and fm.increment.frames == rm.frames
    assert fm.logodds.shape == seq.shape
    observed = rm.observations > 0
    assert observed.sum() > 1000  # the flights saw into the grid
    np.testing.assert_allclose(fm.logodds, seq, rtol=0, atol=1e-4)
    # the increments' order does not matter: reversing the flights gives the same map
    rev = build_fleet_map(logs[::-1], config, VISION, scheduler="sync")
    np.testing.assert_allclose(rev.logodds, fm.logodds, rtol=0, atol=1e-4)


def test_maps_built_separately_merge_on_their_lattice(logs, tmp_path):
    run = CliRunner().invoke
    dirs = []
    for n, p in enumerate(logs[:2]):
        d = tmp_path / f"m{n}"
        res = run(cli, ["build-riskmap", p, "--dem", str(SAMPLES / "dem.tif"), "--geoid-offset", "-32",
                        "-o", str(d)])
        assert res.exit_code == 0, res.output
        dirs.append(str(d))
    res = run(cli, ["merge-riskmaps", *dirs, "-o", str(tmp_path / "merged")])
    assert res.exit_code == 0, res.output
    from uavnav.io.riskmap_increment import read_increment
    from uavnav.io.riskmap_tif import read_riskmap

    merged = read_riskmap(tmp_path / "merged" / "riskmap.tif")
    # every cell of each input map sits in the union grid; where only one flight observed
    # it and no clamp was reached, the merged map is that flight's map
    a = read_riskmap(Path(dirs[0]) / "riskmap.tif")
    inc_a, inc_b = read_increment(dirs[0]), read_increment(dirs[1])
    i0 = round((merged.spec.north - a.spec.north) / a.spec.cell)
    j0 = round((a.spec.west - merged.spec.west) / a.spec.cell)
    k0 = round((a.spec.z_bottom - merged.spec.z_bottom) / a.spec.cell)
    sub = merged.risk[k0:k0 + a.spec.nz, i0:i0 + a.spec.ny, j0:j0 + a.spec.nx]
    only_a = (inc_a.obs > 0) & (a.risk > 0.13) & (a.risk < 0.96)
    b_part = np.zeros_like(only_a)
    # cells of A that B's grid does not reach or B never observed
    b = read_riskmap(Path(dirs[1]) / "riskmap.tif")
    bi0 = round((b.spec.north - a.spec.north) / a.spec.cell)
    bj0 = round((a.spec.west - b.spec.west) / a.spec.cell)
    bk0 = round((a.spec.z_bottom - b.spec.z_bottom) / a.spec.cell)
    kk, ii, jj = np.nonzero(only_a)
    kb, ib, jb = kk + bk0, ii - bi0, jj + bj0
    inside = (kb >= 0) & (kb < b.spec.nz) & (ib >= 0) & (ib < b.spec.ny) & (jb >= 0) & (jb < b.spec.nx)
    seen_b = np.zeros(len(kk), bool)
    seen_b[inside] = inc_b.obs[kb[inside], ib[inside], jb[inside]] > 0
    b_part[kk[seen_b], ii[seen_b], jj[seen_b]] = True
    only_a &= ~b_part
    assert only_a.sum() > 100
    np.testing.assert_allclose(sub[only_a], a.risk[only_a], atol=1e-5)
    # a map on another lattice is refused with a clear message
    shifted = tmp_path / "shifted"
    res = run(cli, ["build-riskmap", logs[2], "--dem", str(SAMPLES / "dem.tif"), "--geoid-offset", "-32",
                    "--cell", "3", "-o", str(shifted)])
    assert res.exit_code == 0, res.output
    res = run(cli, ["merge-riskmaps", dirs[0], str(shifted), "-o", str(tmp_path / "bad")])
    assert res.exit_code == 1 and "cell 3 m differs" in res.output and not (tmp_path / "bad").exists()
