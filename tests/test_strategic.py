"""Strategic planner: exact search, refinement, routes on analytic terrains, waypoints."""

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin
from rasterio.warp import Resampling, reproject
from scipy.ndimage import map_coordinates
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra as cs_dijkstra
from test_dem import write_tif

from uavnav.errors import InputError, NoPathError
from uavnav.io.dem import Dem
from uavnav.strategic import wavelets as wv
from uavnav.strategic.graphsearch import dense_graph, grid_graph, shortest_path
from uavnav.strategic.objectives import CellFields, edge_costs, eq1_objective, path_cost
from uavnav.strategic.planner import TerrainModel, lift_path, plan_route, rdp, select_waypoints

X0, Y0 = 560000.0, 4130000.0


def rc_xy(r, c, cell=30.0):
    return X0 + (c + 0.5) * cell, Y0 - (r + 0.5) * cell


@pytest.mark.parametrize("seed", range(6))
def test_dijkstra_astar_equal_csgraph(seed):
    rng = np.random.default_rng(seed)
    h, w = rng.integers(8, 40, 2)
    valid = rng.random((h, w)) > 0.25
    valid[0, 0] = valid[-1, -1] = True
    g = dense_graph(valid)
    gi = g.index(g.rows, g.cols)
    z = rng.uniform(0, 200, g.size)[gi]
    fields = CellFields(z, rng.uniform(0, 5, g.size), float(rng.uniform(5, 50)), float(rng.uniform(5, 50)))
    obj = eq1_objective(tuple(rng.uniform(0.1, 2, 3)), 2.0, 0.0, 200.0, climb_weight=float(rng.uniform(0, 2)))
    costs = edge_costs(obj, g, fields)
    wts = costs.weights
    s, t = int(g.index([0], [0])[0]), int(g.index([h - 1], [w - 1])[0])
    u = np.repeat(np.arange(g.size), 8)
    m = g.nbr.ravel() >= 0
    mat = csr_matrix((wts.ravel()[m], (u[m], g.nbr.ravel()[m])), shape=(g.size, g.size))
    ref = cs_dijkstra(mat, indices=s)[t]
    if not np.isfinite(ref):
        with pytest.raises(NoPathError):
            shortest_path(g, wts, s, t, "dijkstra")
        return
    rd = shortest_path(g, wts, s, t, "dijkstra", fields.dx, fields.dy, costs.rate_bound)
    ra = shortest_path(g, wts, s, t, "astar", fields.dx, fields.dy, costs.rate_bound)
    assert rd.cost == pytest.approx(ref, rel=1e-12)
    assert ra.cost == pytest.approx(ref, rel=1e-12)
    assert path_cost(wts, g, ra.nodes) == pytest.approx(ref, rel=1e-12)
    assert ra.expanded <= rd.expanded


def test_mcp_form_with_zero_climb():
    # edge = L * (C_u + C_v) / 2 with the per-cell cost C: scikit-image MCP_Geometric's model
    rng = np.random.default_rng(3)
    g = dense_graph(np.ones((6, 7), bool))
    f = CellFields(rng.uniform(0, 100, g.size), rng.uniform(0, 3, g.size), 10.0, 20.0)
    obj = eq1_objective((1.0, 0.7, 0.3), 1.5, 0.0, 100.0, climb_weight=0.0)
    costs = edge_costs(obj, g, f)
    w, c = costs.weights, costs.cell_rate
    u, k = 10, 7  # neighbour (+1, +1)
    v = g.nbr[u, k]
    assert w[u, k] == pytest.approx(np.hypot(10, 20) * (c[u] + c[v]) / 2)


def rough_dem(n=256, seed=0):
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:n, 0:n] / n
    z = 300 * np.sin(3 * x) * np.cos(2 * y) + 150 * y
    z += np.kron(rng.normal(0, 8, (n // 8, n // 8)), np.ones((8, 8)))[:n, :n]
    return z + 400


def test_refinement_never_worse_than_lifted(tmp_path):
    p = write_tif(tmp_path / "r.tif", rough_dem())
    with Dem(p) as d:
        plan = plan_route(d, rc_xy(10, 12), rc_xy(240, 230), level=3, corridor=2)
    assert [lv.level for lv in plan.levels] == [3, 2, 1, 0]
    for lv in plan.levels[1:]:
        assert lv.lifted_cost is not None
        assert lv.cost <= lv.lifted_cost + 1e-9
    # the refined path is a connected 8-path at full resolution from start to goal
    fin = plan.levels[-1]
    steps = np.abs(np.diff(np.c_[fin.rows, fin.cols], axis=0))
    assert steps.max() == 1 and (steps.sum(axis=1) > 0).all()
    assert (fin.rows[0], fin.cols[0]) == (10, 12) and (fin.rows[-1], fin.cols[-1]) == (240, 230)


def test_refined_close_to_full_resolution_optimum(tmp_path):
    p = write_tif(tmp_path / "r.tif", rough_dem(seed=1))
    with Dem(p) as d:
        full = plan_route(d, rc_xy(20, 5), rc_xy(230, 250), level=0, rough_level=3)
        ref = plan_route(d, rc_xy(20, 5), rc_xy(230, 250), level=3, corridor=3, rough_level=3)
    # same objective at level 0 (normalisations do not depend on the level)
    assert ref.stats["e_ref_m"] == pytest.approx(full.stats["e_ref_m"])
    assert full.stats["cost"] <= ref.stats["cost"] + 1e-6
    assert ref.stats["cost"] <= 1.05 * full.stats["cost"]


def test_tiled_model_equals_whole_raster(tmp_path):
    z = rough_dem(200, seed=2)[:, :176]
    p = write_tif(tmp_path / "t.tif", z)
    L = 3
    with Dem(p) as d:
        m = TerrainModel(d, L, tile=64, strip_cells=40 * 176)
        coarse = m.coarse()
        rr, cc = np.mgrid[0:100, 0:88]
        z1, r1, v1 = m.cells(1, rr.ravel(), cc.ravel())
    zf = z.astype(np.float32)
    c = wv.approximations(zf, L)
    e = zf - wv.project(c, L)
    np.testing.assert_allclose(coarse.z, wv.block_reduce(wv.project(c, L), 8), atol=1e-3)
    np.testing.assert_allclose(coarse.rough, wv.block_reduce(e, 8, "rms"), atol=1e-3)
    np.testing.assert_allclose(z1.reshape(100, 88), wv.block_reduce(wv.project(c, 1), 2), atol=1e-3)
    np.testing.assert_allclose(r1.reshape(100, 88), wv.block_reduce(e, 2, "rms"), atol=1e-3)
    assert v1.all() and coarse.valid.all()


def test_flat_dem_gives_straight_line(tmp_path):
    p = write_tif(tmp_path / "f.tif", np.full((128, 160), 250.0))
    with Dem(p) as d:
        for a, b in (((64, 3), (64, 150)), ((5, 5), (120, 120))):
            plan = plan_route(d, rc_xy(*a), rc_xy(*b), level=2, max_spacing=1e9)
            fin = plan.levels[-1]
            dr, dc = b[0] - a[0], b[1] - a[1]
            # every cell lies on the straight segment; two waypoints
            cross = (fin.rows - a[0]) * dc - (fin.cols - a[1]) * dr
            assert np.all(cross == 0)
            assert len(plan.route.xy) == 2
            assert plan.stats["planar_length_m"] == pytest.approx(np.hypot(dr, dc) * 30.0)
            assert plan.stats["max_roughness_m"] < 1e-3


def ridge_dem(n=200):
    y, x = np.mgrid[0:n, 0:n].astype(float)
    ridge = 1000 * np.exp(-(((x - n / 2) / 25) ** 2))
    notch = 1 - 0.9 * np.exp(-(((y - 110) / 8) ** 2))  # a pass at row 110, off the straight line
    return 100 + ridge * notch


def test_ridge_routes_through_pass(tmp_path):
    z = ridge_dem()
    p = write_tif(tmp_path / "ridge.tif", z)
    with Dem(p) as d:
        plan = plan_route(d, rc_xy(60, 20), rc_xy(60, 180), weights=(1, 0, 1), level=2)
        straight = plan_route(d, rc_xy(60, 20), rc_xy(60, 180), weights=(1, 0, 0), level=2,
                              climb_weight=0.0)
    fin = plan.levels[-1]
    crossing = fin.rows[np.argmin(np.abs(fin.cols - 100))]
    assert abs(crossing - 110) <= 6
    assert z[fin.rows, fin.cols].max() < 100 + 1000 * 0.3
    # control: planar distance alone goes straight over the top
    assert np.all(straight.levels[-1].rows == 60)
    assert plan.stats["planar_length_m"] > straight.stats["planar_length_m"]


def test_nodata_respected(tmp_path):
    z = np.full((120, 120), 50.0)
    z[20:100, 55:65] = -9999  # wall across the direct line
    p = write_tif(tmp_path / "nd.tif", z, nodata=-9999)
    with Dem(p) as d:
        plan = plan_route(d, rc_xy(60, 10), rc_xy(60, 110), level=2)
        fin = plan.levels[-1]
        assert np.all(z[fin.rows, fin.cols] == 50.0)
        assert fin.rows.min() < 20 or fin.rows.max() >= 100
        with pytest.raises(InputError, match="nodata"):
            plan_route(d, rc_xy(60, 60), rc_xy(60, 110))
    z2 = np.full((64, 64), 50.0)
    z2[20:40, 20] = z2[20:40, 40] = z2[20, 20:41] = z2[40, 20:41] = -9999  # box around the goal
    with Dem(write_tif(tmp_path / "box.tif", z2, nodata=-9999)) as d, pytest.raises(NoPathError):
        plan_route(d, rc_xy(5, 5), rc_xy(30, 30), level=1)


def test_geographic_and_projected_give_same_route(tmp_path):
    n, cell = 240, 30.0
    y, x = np.mgrid[0:n, 0:n].astype(float)
    valley = 40 + 0.003 * (x - 10) ** 2  # curved V-shaped valley: a well-defined route
    z = 150 + 6.0 * np.abs(y - valley) + 0.4 * x
    tr = from_origin(X0, Y0, cell, cell)
    pp = write_tif(tmp_path / "utm.tif", z, transform=tr)
    # the same terrain resampled to WGS 84 lon/lat at ~ the same resolution
    with rasterio.open(pp) as src:
        from rasterio.warp import calculate_default_transform

        t2, w2, h2 = calculate_default_transform(src.crs, "EPSG:4326", n, n, *src.bounds)
        dst = np.full((h2, w2), np.nan, np.float32)
        reproject(z.astype(np.float32), dst, src_transform=tr, src_crs=src.crs, dst_transform=t2,
                  dst_crs="EPSG:4326", resampling=Resampling.cubic, dst_nodata=np.nan)
    pg = write_tif(tmp_path / "geo.tif", dst, crs="EPSG:4326", transform=t2, nodata=np.nan)
    lonlat = []
    with Dem(pp) as d:
        from uavnav.geo import crs_to_lonlat

        for r, c in ((40, 10), (185, 230)):
            lo, la = crs_to_lonlat(d.crs, *rc_xy(r, c))
            lonlat.append((lo[0], la[0]))
        ends = [tuple(np.ravel(d.to_planning([a], [b]))) for a, b in lonlat]
        # roughness left out: it measures the very resampling that differs between the two
        a = plan_route(d, *ends, weights=(1, 0, 1), level=1)
    with Dem(pg) as d:
        assert d.crs.to_epsg() == 32610
        ends = [tuple(np.ravel(d.to_planning([a_], [b_]))) for a_, b_ in lonlat]
        b = plan_route(d, *ends, weights=(1, 0, 1), level=1)
        cell_b = max(d.dx, d.dy)
    # every point of one path is within a cell of the other path (symmetric Hausdorff)
    da = np.hypot(*(a.path_xy[:, None, :] - b.path_xy[None, :, :]).transpose(2, 0, 1))
    assert max(da.min(axis=0).max(), da.min(axis=1).max()) <= 1.0 * max(cell, cell_b) + 1e-6


def test_waypoints_clear_the_terrain(tmp_path):
    z = rough_dem(192, seed=4)
    p = write_tif(tmp_path / "w.tif", z)
    with Dem(p) as d:
        plan = plan_route(d, rc_xy(8, 8), rc_xy(180, 170), level=2, agl=40.0, max_spacing=1500)
    r = plan.route
    assert len(r.xy) >= 3
    legs = np.hypot(*np.diff(r.xy, axis=0).T)
    assert legs.max() <= 1500 + 1e-6
    # independent check: bilinear terrain along each straight 3D leg, every 2 m
    for i in range(len(r.xy) - 1):
        t = np.linspace(0, 1, int(legs[i] / 2) + 2)
        xy = r.xy[i] + t[:, None] * (r.xy[i + 1] - r.xy[i])
        col = (xy[:, 0] - X0) / 30.0 - 0.5
        row = (Y0 - xy[:, 1]) / 30.0 - 0.5
        terr = map_coordinates(z, [row, col], order=1, mode="nearest")
        line = r.alt_amsl[i] + t * (r.alt_amsl[i + 1] - r.alt_amsl[i])
        assert (line - terr).min() >= 40.0 - 1e-3
        assert r.waypoint_props[i]["min_clearance_m"] >= 40.0 - 0.01
    # some leg is flown at exactly --agl over its highest cell (altitudes are not padded)
    assert min(p["min_clearance_m"] for p in r.waypoint_props[:-1]) == pytest.approx(40.0, abs=0.5)


def test_rdp_and_spacing():
    x = np.arange(11.0)
    xy = np.c_[x, 2 * (5 - np.abs(x - 5))]  # two straight pieces meeting at (5, 10)
    assert rdp(xy, 1.0).tolist() == [0, 5, 10]
    assert rdp(xy, 10.5).tolist() == [0, 10]
    idx = select_waypoints(np.c_[np.arange(101.0), np.zeros(101)], 1.0, 30.0)
    assert idx.tolist() == [0, 25, 50, 75, 100]


def test_lift_path_is_connected():
    r, c = lift_path(np.array([0, 1, 2, 2]), np.array([0, 1, 1, 2]), (1, 0), (5, 4))
    steps = np.abs(np.diff(np.c_[r, c], axis=0))
    assert steps.max() == 1 and (r[0], c[0]) == (1, 0) and (r[-1], c[-1]) == (5, 4)


def test_bad_arguments(tmp_path):
    p = write_tif(tmp_path / "a.tif", np.full((64, 64), 5.0))
    with Dem(p) as d:
        s, g = rc_xy(5, 5), rc_xy(50, 50)
        with pytest.raises(InputError, match="outside"):
            plan_route(d, (0.0, 0.0), g)
        with pytest.raises(InputError, match="weights"):
            plan_route(d, s, g, weights=(1, -1, 0))
        with pytest.raises(InputError, match="weight"):
            plan_route(d, s, g, weights=(0, 0, 0))
        with pytest.raises(InputError, match="level"):
            plan_route(d, s, g, level=9)
        with pytest.raises(InputError, match="same DEM cell"):
            plan_route(d, s, s)


def eq1_edges_reference(g, f, weights, e_ref, z_min, z_range, climb):
    """Independent twin of eq. (1): every edge costed from the definitions, one by one."""
    a1, a2, a3 = weights
    offsets = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]
    e = np.nan_to_num(f.rough) / e_ref
    q = np.maximum(f.z - z_min, 0.0) / z_range
    w = np.full((g.size, 8), np.inf)
    for u in range(g.size):
        for n, (dr, dc) in enumerate(offsets):
            v = g.nbr[u, n]
            if v < 0:
                continue
            planar = np.hypot(dr * f.dy, dc * f.dx)
            dist = np.hypot(planar, climb * (f.z[v] - f.z[u]))
            w[u, n] = a1 * dist + a2 * planar * (e[u] + e[v]) / 2 + a3 * planar * (q[u] + q[v]) / 2
    return w


@pytest.mark.parametrize("climb", [0.0, 1.0, 2.5])
def test_edge_kernel_equals_the_eq1_definitions(climb):
    rng = np.random.default_rng(5)
    valid = rng.random((30, 40)) > 0.2
    g = dense_graph(valid)
    f = CellFields(rng.uniform(0, 300, g.size), rng.uniform(0, 4, g.size), 12.0, 17.0)
    obj = eq1_objective((0.7, 1.3, 0.4), 2.0, 10.0, 250.0, climb_weight=climb)
    ref = eq1_edges_reference(g, f, (0.7, 1.3, 0.4), 2.0, 10.0, 250.0, climb)
    np.testing.assert_allclose(edge_costs(obj, g, f).weights, ref, rtol=1e-12)
    # the dense graph matches the generic (sorted-key) construction
    g2 = grid_graph(*np.nonzero(valid))
    np.testing.assert_array_equal(g.nbr, g2.nbr)


def test_refined_close_to_optimum_large(tmp_path):
    """The benchmark's claim at 1024^2 without scikit-image: refinement from level 3 stays
    within 5 % of the exact full-resolution optimum of the same objective."""
    n = 1024
    rng = np.random.default_rng(11)
    k = np.hypot(*np.meshgrid(np.fft.fftfreq(n), np.fft.rfftfreq(n), indexing="ij"))
    k[0, 0] = 1
    spec = k ** -2.1 * np.exp(2j * np.pi * rng.random(k.shape))
    spec[0, 0] = 0
    z = np.fft.irfft2(spec, s=(n, n))
    z = 1200 * (z - z.min()) / np.ptp(z)
    p = write_tif(tmp_path / "big.tif", z, transform=from_origin(X0, Y0, 10.0, 10.0))
    with Dem(p) as d:
        s = (X0 + 40.5 * 10, Y0 - 40.5 * 10)
        g = (X0 + 990.5 * 10, Y0 - 1000.5 * 10)
        full = plan_route(d, s, g, level=0, rough_level=3, climb_weight=0.0)
        ref = plan_route(d, s, g, level=3, climb_weight=0.0)
    assert full.stats["cost"] <= ref.stats["cost"] + 1e-6
    assert ref.stats["cost"] <= 1.05 * full.stats["cost"]


@pytest.mark.parametrize("seed", range(8))
def test_search_with_bounds_and_zero_cost_edges_equals_csgraph(seed):
    # the bucketed search corrects labels within a bucket: exact with zero-cost edges (no
    # distance term over flat low ground) and with an upper bound from a feasible path
    rng = np.random.default_rng(100 + seed)
    h, w = rng.integers(10, 50, 2)
    valid = rng.random((h, w)) > 0.2
    valid[0, 0] = valid[-1, -1] = True
    g = grid_graph(*np.nonzero(valid))
    gi = g.index(g.rows, g.cols)
    z = np.where(rng.random(g.size) < 0.5, 0.0, rng.uniform(0, 200, g.size))[gi]
    rough = np.where(rng.random(g.size) < 0.5, 0.0, rng.uniform(0, 5, g.size))
    fields = CellFields(z, rough, 10.0, 10.0)
    costs = edge_costs(eq1_objective((0.0, 1.0, 1.0), 2.0, 0.0, 200.0, climb_weight=0.0), g, fields)
    wts = costs.weights
    s, t = int(g.index([0], [0])[0]), int(g.index([h - 1], [w - 1])[0])
    u = np.repeat(np.arange(g.size), 8)
    m = g.nbr.ravel() >= 0
    ref = cs_dijkstra(csr_matrix((wts.ravel()[m], (u[m], g.nbr.ravel()[m])), shape=(g.size, g.size)),
                      indices=s)[t]
    if not np.isfinite(ref):
        return
    for bound in (np.inf, ref, 2 * ref + 1, 0.5 * ref):  # the last is wrong: searched again without it
        for alg in ("astar", "dijkstra"):
            r = shortest_path(g, wts, s, t, alg, 10.0, 10.0, costs.rate_bound, bound=bound)
            assert r.cost == pytest.approx(ref, rel=1e-12, abs=1e-9)
            assert path_cost(wts, g, r.nodes) == pytest.approx(ref, rel=1e-12, abs=1e-9)
            assert r.nodes[0] == s and r.nodes[-1] == t


@pytest.mark.parametrize("seed", range(6))
def test_astar_on_directed_weights_equals_csgraph(seed):
    # A* searches from both ends, the backward front on the reversed edges: with weights that
    # differ by direction (u -> v not v -> u) a wrong reversal would give a wrong cost or path
    rng = np.random.default_rng(200 + seed)
    h, w = rng.integers(10, 45, 2)
    valid = rng.random((h, w)) > 0.2
    valid[0, 0] = valid[-1, -1] = True
    g = dense_graph(valid)
    dx, dy = 10.0, 7.0
    from uavnav.strategic.graphsearch import OFFSETS

    planar = np.hypot(OFFSETS[:, 0] * dy, OFFSETS[:, 1] * dx)
    wts = planar * (1.0 + rng.exponential(1.0, (g.size, 8)))  # >= 1 per metre: rate 1 is admissible
    wts[g.nbr < 0] = np.inf
    s, t = int(g.index([0], [0])[0]), int(g.index([h - 1], [w - 1])[0])
    u = np.repeat(np.arange(g.size), 8)
    m = g.nbr.ravel() >= 0
    mat = csr_matrix((wts.ravel()[m], (u[m], g.nbr.ravel()[m])), shape=(g.size, g.size))
    ref = cs_dijkstra(mat, indices=s)[t]
    if not np.isfinite(ref):
        with pytest.raises(NoPathError):
            shortest_path(g, wts, s, t, "astar", dx, dy, 1.0)
        return
    back = cs_dijkstra(mat, indices=t)[s]  # the return trip costs something else
    assert not back == pytest.approx(ref, rel=1e-9)
    for alg in ("astar", "dijkstra"):
        r = shortest_path(g, wts, s, t, alg, dx, dy, 1.0)
        assert r.cost == pytest.approx(ref, rel=1e-12)
        assert path_cost(wts, g, r.nodes) == pytest.approx(ref, rel=1e-12)
        assert r.nodes[0] == s and r.nodes[-1] == t
