"""Risk-map outputs: GeoTIFF round trip, the MCAP time series, the figure, the CLI options."""

from __future__ import annotations

import click
import numpy as np
import pytest
import rasterio
from affine import Affine
from click.testing import CliRunner
from test_riskmap import H_TEST, K_TEST, W_TEST, look_at, render_depth
from uavnav.cli.riskmap_options import riskmap_options

from uavnav.errors import ConfigError, InputError
from uavnav.grid import GridSpec
from uavnav.io.riskmap_mcap import iter_snapshots, read_grid_metadata
from uavnav.io.riskmap_tif import read_riskmap
from uavnav.riskmap.map import RiskMap
from uavnav.riskmap.model import SensorModel
from uavnav.riskmap.setup import RiskMapConfig, build_riskmap_sink
from uavnav.riskmap.sink import RiskMapSink

CRS = "EPSG:32610"
W0, N0, Z0 = 550000.0, 4130080.0, 100.0


def scene_spec():
    return GridSpec(CRS, W0, N0, Z0, 2.0, 60, 40, 20)  # 120 x 80 x 40 m


def fly(sink: RiskMapSink, n=12, boxes=(), ground_z=Z0 + 4.0, t0=50.0):
    """A straight pass eastwards at 30 m above ground, camera pitched 20° down, 10 Hz."""
    for f in range(n):
        eye = np.array([W0 + 5.0 + 2.0 * f, N0 - 40.0, Z0 + 34.0])
        T = look_at(eye, eye + [np.cos(np.radians(20)), 0, -np.sin(np.radians(20))])
        depth = render_depth(T, boxes, ground_z=ground_z)
        var = 0.01 + (0.01 * np.nan_to_num(depth, posinf=0)) ** 2
        sink.update(t0 + 0.1 * f, depth, var, K_TEST, T, np.diag([0.04, 0.04, 0.09, 1e-6, 1e-6, 1e-6]))
    return T


def test_geotiff_round_trip_and_mcap_snapshots(tmp_path):
    spec = scene_spec()
    prior = np.full(spec.shape, 0.3, np.float32)
    ground = np.full((spec.ny, spec.nx), Z0 + 4.0, np.float32)
    box = (W0 + 70.0, N0 - 46.0, Z0 + 4.0, W0 + 76.0, N0 - 34.0, Z0 + 24.0)
    rm = RiskMap(spec, prior, sensor=SensorModel(xi=2.0))
    with RiskMapSink(
        rm,
        tmp_path,
        ground=ground,
        snapshot_every=0.35,
        png=tmp_path / "riskmap.png",
        tags={"UAVNAV_PRIOR_MODEL": "flat 0.3 (test)"},
    ) as sink:
        T_last = fly(sink, boxes=[box])
    final = rm.probability()

    data = read_riskmap(tmp_path / "riskmap.tif")
    assert data.spec == spec
    np.testing.assert_array_equal(data.risk, final)
    np.testing.assert_array_equal(data.prior, prior)
    np.testing.assert_array_equal(data.ground, ground)
    assert data.tags["UAVNAV_XI"] == "2" and data.tags["UAVNAV_PRIOR_MODEL"] == "flat 0.3 (test)"
    assert float(data.tags["UAVNAV_Z_LAYER0"]) == Z0 + 1.0 and float(data.tags["UAVNAV_CELL"]) == 2.0
    with rasterio.open(tmp_path / "riskmap.tif") as src:
        assert src.crs.to_epsg() == 32610 and src.count == spec.nz
        assert src.transform == Affine(2.0, 0, W0, 0, -2.0, N0)
        assert src.descriptions[0] == f"risk R at z={Z0 + 1.0:.2f} m AMSL"
        assert src.descriptions[-1] == f"risk R at z={Z0 + 39.0:.2f} m AMSL"
    assert (tmp_path / "riskmap.png").stat().st_size > 10_000

    # the box front became occupied, free air in front of it is free
    k, i, j = spec.world_to_index(np.array([W0 + 71.0, N0 - 40.0, Z0 + 15.0]))
    assert final[k, i, j] > 0.8
    k, i, j = spec.world_to_index(np.array([W0 + 55.0, N0 - 40.0, Z0 + 15.0]))
    assert final[k, i, j] < 0.2

    assert read_grid_metadata(tmp_path / "riskmap.mcap") == spec
    snaps = list(iter_snapshots(tmp_path / "riskmap.mcap"))
    assert [round(s.t, 3) for s in snaps] == [50.0, 50.4, 50.8, 51.1]  # every 0.35 s + the last frame
    np.testing.assert_allclose(snaps[-1].risk, final, atol=0.5 / 255 + 1e-7)  # stored as uint8
    np.testing.assert_allclose(snaps[-1].position, T_last[:3, 3], atol=1e-6)
    assert all(s.spec == spec and s.risk.dtype == np.float32 for s in snaps)
    # the map grows: more cells leave the prior over time
    changed = [int(np.count_nonzero(np.abs(s.risk - prior) > 0.05)) for s in snaps]
    assert changed == sorted(changed) and changed[0] < changed[-1]
    assert sink.summary()["frames_used"] == 12


def test_failed_run_leaves_no_outputs(tmp_path):
    spec = scene_spec()
    with pytest.raises(RuntimeError), RiskMapSink(RiskMap(spec, 0.5), tmp_path) as sink:
        fly(sink, n=2)
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_iter_snapshots_rejects_other_files(tmp_path):
    with pytest.raises(InputError):
        list(iter_snapshots(tmp_path / "missing.mcap"))
    (tmp_path / "x.mcap").write_bytes(b"not an mcap")
    with pytest.raises(InputError):
        list(iter_snapshots(tmp_path / "x.mcap"))


def test_riskmap_options_and_sink_factory(tmp_path):
    # a DEM: flat terrain at Z0 + 4 over the scene
    dem = tmp_path / "dem.tif"
    with rasterio.open(
        dem,
        "w",
        driver="GTiff",
        width=200,
        height=200,
        count=1,
        dtype="float32",
        crs=CRS,
        transform=Affine(1.0, 0, W0 - 40, 0, -1.0, N0 + 40),
    ) as dst:
        dst.write(np.full((1, 200, 200), Z0 + 4.0, np.float32))
    got = {}

    @click.command()
    @riskmap_options
    def cmd(riskmap_opts):
        got["opts"] = riskmap_opts

    r = CliRunner().invoke(
        cmd,
        [
            "--cell",
            "2",
            "--xi",
            "1.5",
            "--bounds",
            f"{W0},{N0 - 80},{W0 + 120},{N0}",
            "--snapshot-every",
            "0",
        ],
    )
    assert r.exit_code == 0, r.output
    opts = got["opts"]
    assert opts.xi == 1.5 and opts.bounds == (W0, N0 - 80, W0 + 120, N0) and opts.p_clamp == (0.02, 0.98)
    r = CliRunner().invoke(cmd, ["--p-clamp", "0.9,0.1"])
    assert r.exit_code != 0 and "MIN < MAX" in r.output
    r = CliRunner().invoke(cmd, ["--bounds", "1,2,3"])
    assert r.exit_code != 0 and "comma-separated" in r.output
    assert "--corridor" in CliRunner().invoke(cmd, ["--help"]).output

    traj = np.array([[W0 + 5, N0 - 40, Z0 + 34], [W0 + 27, N0 - 40, Z0 + 34]])
    sink = build_riskmap_sink(opts, dem_path=dem, trajectory=traj, crs=CRS, outdir=tmp_path / "out")
    sp = sink.spec
    assert (sp.west, sp.north, sp.nx, sp.ny) == (W0, N0, 60, 40)
    assert sp.z_bottom <= Z0 + 4.0 - 2.0 and sp.z_top >= Z0 + 34 + opts.z_margin
    # DEM prior: under the terrain occupied, above it the height curve
    k_under = int((Z0 + 1.0 - sp.z_bottom) // 2)
    assert np.all(sink.map.prior[k_under] > 0.97) and np.all(sink.map.prior[-1] < 0.1)
    with sink:
        fly(sink, n=3)
    assert (tmp_path / "out" / "riskmap.tif").exists()
    assert len(list(iter_snapshots(tmp_path / "out" / "riskmap.mcap"))) == 1  # --snapshot-every 0: final only
    d = read_riskmap(tmp_path / "out" / "riskmap.tif")
    assert "exp(-h/15 m)" in d.tags["UAVNAV_PRIOR_MODEL"]
    np.testing.assert_allclose(d.ground, Z0 + 4.0)
    with pytest.raises(InputError):
        build_riskmap_sink(RiskMapConfig(), crs=CRS, outdir=tmp_path)
    # the library validates its config; the CLI names the option from ConfigError.field
    with pytest.raises(ConfigError, match="r_clamp: need 0 < MIN < MAX < 1") as err:
        RiskMapConfig(r_clamp=(0.5, 0.4))
    assert isinstance(err.value, InputError) and err.value.field == "r_clamp"
    r = CliRunner().invoke(cmd, ["--r-clamp", "0.5,0.4"])
    assert r.exit_code == 1 and r.output.strip() == "Error: --r-clamp: need 0 < MIN < MAX < 1, got 0.5,0.4"
    r = CliRunner().invoke(cmd, ["--prior-curve", "1.5,0.05,15"])
    assert r.exit_code == 1
    assert r.output.strip() == "Error: --prior-curve: P_GROUND must be in (0, 1), got 1.5"
    for bad in (dict(bounds=(1.0, 2.0, 3.0)), dict(xi=0.0), dict(prior=1.0), dict(cell=-1.0),
                dict(sigma_max=0.0), dict(footprint_rank=5), dict(prior_curve=(0.4, 0.05, 0.0))):
        with pytest.raises(ConfigError) as err:
            RiskMapConfig(**bad)
        assert err.value.field == next(iter(bad))
    assert W_TEST == 320 and H_TEST == 240


def test_end_to_end_on_the_samples_against_simulator_truth(samples, tmp_path):
    """True depth of the sample flight + depth-from-motion-like noise -> sink -> files; scored vs truth."""
    from uavnav.sim.truth import Truth

    truth = Truth.load(samples / "flight.truth.npz")
    n = 60  # the first 6 s of the flight
    opts = RiskMapConfig(max_range=100.0)
    traj = truth.T_map_cam[:n, :3, 3]
    sink = build_riskmap_sink(
        opts,
        dem_path=samples / "dem.tif",
        trajectory=traj,
        crs=truth.crs,
        outdir=tmp_path,
        png=tmp_path / "riskmap.png",
    )
    spec = sink.spec
    rng = np.random.default_rng(0)
    vis = np.zeros(spec.shape, np.uint16)
    xyz = np.stack(np.meshgrid(spec.z_centers(), spec.y_centers(), spec.x_centers(), indexing="ij")[::-1], -1)
    with sink:
        for i in range(n):
            d = truth.depth(i)
            rho = 1.0 / d + 3e-4 * rng.standard_normal(d.shape)
            depth = np.where(np.isfinite(d), 1.0 / rho, np.nan).astype(np.float32)
            var = (3e-4 * depth.astype(float) ** 2) ** 2
            sink.update(truth.stamps[i], depth, var, truth.K, truth.T_map_cam[i], None)
            if i % 3 == 0:  # which cells the camera truly saw unoccluded (every third frame)
                Ti = np.linalg.inv(truth.T_map_cam[i])
                pc = xyz @ Ti[:3, :3].T + Ti[:3, 3]
                z = pc[..., 2]
                with np.errstate(invalid="ignore", divide="ignore"):
                    u = np.rint(truth.K[0, 0] * pc[..., 0] / z + truth.K[0, 2])
                    v = np.rint(truth.K[1, 1] * pc[..., 1] / z + truth.K[1, 2])
                ok = (z > 1) & (z < 80) & (u >= 0) & (u < truth.width) & (v >= 0) & (v < truth.height)
                dd = np.full(z.shape, -np.inf)
                dd[ok] = d[v[ok].astype(int), u[ok].astype(int)]
                vis += ok & (z - dd <= 1.8)
    s = sink.summary()
    assert s["frames_used"] == n and s["snapshots"] >= 6
    data = read_riskmap(tmp_path / "riskmap.tif")
    assert data.spec == spec and "exp(-h/" in data.tags["UAVNAV_PRIOR_MODEL"]
    terr, obst = truth.occupancy(spec)
    seen_obst = (obst >= 0.5) & (vis >= 2)
    seen_free = (terr == 0) & (obst == 0) & (vis >= 2)
    assert seen_obst.sum() > 50 and seen_free.sum() > 5000
    detection = np.mean(data.risk[seen_obst] > 0.8)
    false_alarm = np.mean(data.risk[seen_free] > 0.8)
    assert detection > 0.8, detection
    assert false_alarm < 0.01, false_alarm
    # cells never observed keep their prior; under the DEM surface that is "occupied"
    unseen = sink.map.observations == 0
    assert np.max(np.abs(data.risk[unseen] - data.prior[unseen])) < 0.02
    assert np.all(data.risk[unseen & (data.prior > 0.97)] > 0.97)
    snaps = list(iter_snapshots(tmp_path / "riskmap.mcap"))
    np.testing.assert_allclose(snaps[-1].risk, data.risk, atol=0.5 / 255 + 1e-7)


def test_riskmap_files_are_valid_cogs_with_units_descriptions_and_own_tags(tmp_path):
    """riskmap*.tif: COGs (rio-cogeo's validator, GDAL's rules) with overviews, band units and
    descriptions; each companion says what it holds; the max layer and the QGIS styles."""
    import xml.etree.ElementTree as ET

    from rio_cogeo.cogeo import cog_validate

    from uavnav.io.riskmap_tif import RISK_COLORS, companion_paths, riskmap_paths, write_riskmap

    spec = GridSpec(CRS, W0, N0, Z0, 2.0, 300, 260, 12)  # big enough for an overview of 128-px tiles
    rng = np.random.default_rng(3)
    risk = rng.uniform(0, 1, spec.shape).astype(np.float32)
    prior = np.full(spec.shape, 0.3, np.float32)
    ground = np.full((spec.ny, spec.nx), Z0 + 5.0, np.float32)
    ground[:, :10] = np.nan
    write_riskmap(tmp_path / "riskmap.tif", risk, prior, ground, spec,
                  {"UAVNAV_CONTENT": "posterior R (test)", "UAVNAV_XI": 2.0}, flight_level=Z0 + 15.0)
    rp, pp, gp = riskmap_paths(tmp_path / "riskmap.tif")
    mp, rq, mq = companion_paths(tmp_path / "riskmap.tif")
    for f in (rp, pp, gp, mp):
        valid, errors, _warnings = cog_validate(str(f))
        assert valid and not errors, (f, errors)
        with rasterio.open(f) as src:
            assert src.overviews(1), f
            assert all(src.block_shapes[b] == (128, 128) for b in range(src.count))
    with rasterio.open(rp) as src:
        assert src.units == ("1",) * spec.nz and src.descriptions[0] == f"risk R at z={Z0 + 1.0:.2f} m AMSL"
        assert src.tags()["UAVNAV_CONTENT"] == "posterior R (test)" and src.tags()["UAVNAV_FLIGHT_LEVEL"]
    with rasterio.open(pp) as src:
        assert src.tags()["UAVNAV_CONTENT"].startswith("prior") and src.tags()["UAVNAV_XI"] == "2.0"
        assert src.descriptions[-1] == f"prior R0 at z={Z0 + 23.0:.2f} m AMSL"
    with rasterio.open(gp) as src:
        t = src.tags()
        assert src.count == 1 and src.units == ("m",) and src.descriptions == ("terrain elevation (m AMSL)",)
        assert t["UAVNAV_CONTENT"].startswith("terrain") and "UAVNAV_LAYOUT" not in t and "UAVNAV_XI" not in t
    with rasterio.open(mp) as src:
        mx = src.read(1)
        assert src.units == ("1",) and "flight level" in src.descriptions[0]
    # the max over the cells entirely above the terrain (z_bottom + 2k >= 105) with centre <= 115 m
    zc = spec.z_centers()
    ks = [k for k in range(spec.nz) if zc[k] - 1.0 >= Z0 + 5.0 and zc[k] <= Z0 + 15.0]
    assert ks == [3, 4, 5, 6, 7]
    np.testing.assert_array_equal(mx[:, 10:], risk[ks][:, :, 10:].max(axis=0))
    np.testing.assert_array_equal(mx[:, :10], risk[: 8][:, :, :10].max(axis=0))  # no ground: all below
    data = read_riskmap(rp)  # the companions do not disturb the reader
    np.testing.assert_array_equal(data.risk, risk)
    np.testing.assert_array_equal(data.ground, ground)
    for q, band in ((rq, 8), (mq, 1)):  # flight level 115 m is in layer 7 (114-116 m)
        root = ET.parse(q).getroot()
        rend = root.find("pipe/rasterrenderer")
        assert rend.get("type") == "singlebandpseudocolor" and rend.get("band") == str(band)
        items = rend.findall("rastershader/colorrampshader/item")
        assert [(float(i.get("value")), i.get("color")) for i in items] == list(RISK_COLORS)
