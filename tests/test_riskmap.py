"""Specifications of the risk map: sensor model (5), updating law (4), the frustum update, the prior."""

from __future__ import annotations

import numpy as np
import pytest
import rasterio
from affine import Affine
from scipy.integrate import quad
from scipy.stats import norm

from uavnav.errors import ConfigError, InputError
from uavnav.grid import GridSpec
from uavnav.io.dem import dem_on_grid
from uavnav.io.route import Route
from uavnav.riskmap._reference import ReferenceRiskMap
from uavnav.riskmap.grid_setup import altitude_span, extent_around_route, extent_around_trajectory, make_grid
from uavnav.riskmap.map import RiskMap
from uavnav.riskmap.model import SensorModel, logit, sensor_model, update_logodds, update_probability
from uavnav.riskmap.prior import HeightPrior, prior_from_dem

# the compiled kernel and its numpy twin (the centre-pixel method)
ENGINES = {"numba": RiskMap, "numpy": ReferenceRiskMap}

# ---------------------------------------------------------------------------------------
# a tiny analytic renderer: axis-aligned boxes over a horizontal ground plane
# ---------------------------------------------------------------------------------------

K_TEST = np.array([[160.0, 0, 159.5], [0, 160.0, 119.5], [0, 0, 1]])
W_TEST, H_TEST = 320, 240


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_map_cam of a camera at ``eye`` looking at ``target`` (optical frame x right, y down, z fwd)."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = eye
    return T


def render_depth(T_map_cam, boxes=(), ground_z=None, K=K_TEST, w=W_TEST, h=H_TEST) -> np.ndarray:
    """True depth (m along the optical axis, inf where nothing is hit) by analytic ray casting."""
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    d = rays @ T_map_cam[:3, :3].T  # map-frame direction with unit optical-axis component
    o = T_map_cam[:3, 3]
    depth = np.full((h, w), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for b in boxes:
            lo, hi = np.asarray(b[:3], float), np.asarray(b[3:], float)
            t1 = (lo - o) / d
            t2 = (hi - o) / d
            tn = np.nanmax(np.minimum(t1, t2), axis=-1)
            tf = np.nanmin(np.maximum(t1, t2), axis=-1)
            hit = (tf >= tn) & (tf > 0)
            depth = np.where(hit, np.minimum(depth, np.maximum(tn, 0)), depth)
        if ground_z is not None:
            tg = (ground_z - o[2]) / d[..., 2]
            depth = np.where((tg > 0) & np.isfinite(tg), np.minimum(depth, tg), depth)
    return depth


def cell_grid(west, south, zb, nx, ny, nz, cell=2.0) -> GridSpec:
    return GridSpec("EPSG:32610", west, south + ny * cell, zb, cell, nx, ny, nz)


def centres(spec):
    zz, yy, xx = np.meshgrid(spec.z_centers(), spec.y_centers(), spec.x_centers(), indexing="ij")
    return xx, yy, zz


# ---------------------------------------------------------------------------------------
# sensor model (5)
# ---------------------------------------------------------------------------------------


def test_sensor_model_reference_check_values():
    p = sensor_model(np.array([-1.0, 0.0, 1.0, 5.0]), 0.5, 2.0, 0.3)
    np.testing.assert_allclose(p, [0.022626, 0.48955, 0.8811, 0.335859], atol=6e-6)


@pytest.mark.parametrize(
    "s,sigma,xi,r0", [(-0.7, 0.5, 2.0, 0.3), (0.4, 1.3, 0.8, 0.6), (2.5, 0.3, 1.5, 0.1), (6.0, 2.0, 3.0, 0.5)]
)
def test_sensor_model_matches_direct_integration(s, sigma, xi, r0):
    """Brute-force twin: surface D ~ N(0, σ²), cell at s; occupied iff D ≤ s ≤ D + T, T Rayleigh(ξ);
    behind the obstacle (s > D + T) the cell keeps the prior."""

    def integrand(dd):
        u = s - dd  # depth of the cell behind the surface
        p_inside = np.exp(-u * u / (2 * xi * xi))  # P(T >= u)
        return norm.pdf(dd, 0.0, sigma) * (p_inside + (1 - p_inside) * r0)

    ref, _ = quad(integrand, -12 * sigma, s, limit=200)
    assert sensor_model(s, sigma, xi, r0) == pytest.approx(ref, abs=1e-7)


def test_sensor_model_limits():
    r0 = 0.3
    assert sensor_model(-np.inf, 0.5, 2.0, r0) == 0.0  # ray saw through: free
    assert sensor_model(-50.0, 0.5, 2.0, r0) < 1e-9
    assert sensor_model(60.0, 0.5, 2.0, r0) == pytest.approx(r0, abs=1e-9)  # hidden: prior
    assert sensor_model(0.0, 1e5, 2.0, r0) == pytest.approx(r0 / 2, abs=1e-3)  # σ -> inf: R0/2
    s = np.linspace(-3, 8, 4001)
    p = sensor_model(s, 0.5, 2.0, r0)
    assert s[np.argmax(p)] == pytest.approx(0.94, abs=0.02) and p.max() == pytest.approx(0.882, abs=2e-3)
    # float32 input stays float32 and agrees
    p32 = sensor_model(s.astype(np.float32), np.float32(0.5), 2.0, np.float32(r0))
    assert p32.dtype == np.float32
    np.testing.assert_allclose(p32, p, atol=2e-6)


# ---------------------------------------------------------------------------------------
# updating law (4)
# ---------------------------------------------------------------------------------------


def test_law4_measurement_equal_to_prior_changes_nothing():
    r0 = np.array([0.05, 0.3, 0.5, 0.9])
    l_prev = logit(np.array([0.2, 0.7, 0.5, 0.95]))
    np.testing.assert_allclose(update_logodds(l_prev, r0, r0), l_prev, atol=1e-12)


def test_law4_independent_measurements_commute_and_match_paper_form():
    rng = np.random.default_rng(3)
    r0 = rng.uniform(0.05, 0.95, 50)
    r = rng.uniform(0.05, 0.95, 50)
    p1, p2 = rng.uniform(0.02, 0.98, (2, 50))
    a = update_logodds(update_logodds(logit(r), p1, r0), p2, r0)
    b = update_logodds(update_logodds(logit(r), p2, r0), p1, r0)
    np.testing.assert_allclose(a, b, atol=1e-12)
    # the paper's probability form of (4) is the same law
    np.testing.assert_allclose(
        update_probability(r, p1, r0), 1 / (1 + np.exp(-update_logodds(logit(r), p1, r0))), atol=1e-12
    )
    # from the prior, one update gives exactly p (R_1 = p when R_0 = prior)
    np.testing.assert_allclose(update_probability(r0, p1, r0), p1, atol=1e-12)


# ---------------------------------------------------------------------------------------
# the frustum update
# ---------------------------------------------------------------------------------------


def wall_setup(prior=0.3):
    spec = cell_grid(-4.0, -30.0, -20.0, 40, 30, 20)  # x -4..76, y -30..30, z -20..20
    wall = (40.0, -200.0, -200.0, 44.0, 200.0, 200.0)  # face at x = 40, 4 m thick
    T = look_at((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    return spec, wall, T, RiskMap(spec, prior, sensor=SensorModel(xi=2.0))


def test_wall_seen_head_on_occupied_at_depth_free_before_prior_behind():
    spec, wall, T, rm = wall_setup()
    depth = render_depth(T, [wall])
    assert np.allclose(depth, 40.0)
    for _ in range(5):
        rm.update(depth, np.full(depth.shape, 0.1**2), K_TEST, T)
    R = rm.probability()
    xx, yy, zz = centres(spec)
    in_fov = (np.abs(yy) < 0.8 * xx) & (np.abs(zz) < 0.6 * xx) & (xx > 2)
    face = in_fov & (xx == 41.0)
    front = in_fov & (xx < 37.0)
    behind = xx > 40 + 4 * rm.sensor.xi + spec.cell
    assert face.sum() > 100 and front.sum() > 1000
    assert np.all(R[face] > 0.8), R[face].min()
    assert np.all(R[front] < 0.2), R[front].max()
    np.testing.assert_allclose(R[behind], 0.3, atol=2e-3)
    # outside the field of view (behind the camera) nothing changed
    np.testing.assert_array_equal(R[xx < 0], np.float32(0.3))
    assert rm.observations[face].min() == 5 and rm.observations[behind].max() == 0


def brute_force_update(rm: RiskMap, depth, var, K, T):
    """Per-cell loop twin of RiskMap.update (no frustum block, no vectorisation)."""
    spec, sm = rm.spec, rm.sensor
    l = rm.logodds.astype(np.float64).copy()
    Tinv = np.linalg.inv(T)
    h, w = depth.shape
    lmin, lmax = logit(np.array(rm.r_clamp))
    for k in range(spec.nz):
        for i in range(spec.ny):
            for j in range(spec.nx):
                pw = spec.index_to_world([k, i, j])
                pc = Tinv[:3, :3] @ pw + Tinv[:3, 3]
                if not (sm.min_range < pc[2] < sm.max_range):
                    continue
                u = K[0, 0] * pc[0] / pc[2] + K[0, 2]
                v = K[1, 1] * pc[1] / pc[2] + K[1, 2]
                ui, vi = int(np.rint(u)), int(np.rint(v))
                if not (0 <= ui < w and 0 <= vi < h):
                    continue
                d, dv = depth[vi, ui], var[vi, ui]
                if not (d > 0) or not np.isfinite(dv):
                    continue
                sig = np.sqrt(dv + spec.cell**2 / 12)
                if (
                    sig > sm.sigma_max
                    or sig > sm.rel_sigma_max * (d if np.isfinite(d) else sm.max_range) + spec.cell
                ):
                    continue
                r0 = rm.prior[k, i, j]
                p = np.clip(sensor_model(pc[2] - d, sig, sm.xi, r0), *sm.p_clamp)
                l0 = logit(r0)
                l[k, i, j] = np.clip(l[k, i, j] + logit(p) - l0, min(lmin, l0), max(lmax, l0))
    return l


@pytest.mark.parametrize("engine", ["numba", "numpy"])
def test_update_matches_per_cell_brute_force_and_touches_only_the_frustum_block(engine):
    spec = cell_grid(-10.0, -20.0, 0.0, 30, 24, 12)
    rng = np.random.default_rng(1)
    prior = rng.uniform(0.1, 0.6, spec.shape).astype(np.float32)
    rm = ENGINES[engine](spec, prior, sensor=SensorModel(xi=1.5, max_range=60.0, footprint=False))
    T = look_at((-6.0, -15.0, 18.0), (30.0, 10.0, 2.0))
    depth = render_depth(T, [(20.0, 0.0, 0.0, 26.0, 6.0, 12.0)], ground_z=1.0)
    var = (0.05 + 0.002 * np.nan_to_num(depth, posinf=0) ** 2).astype(np.float32)
    depth[100:120, 50:90] = np.nan  # no usable depth
    var[10:30, 200:240] = np.inf
    ref = brute_force_update(rm, depth, var, K_TEST, T)
    st = rm.update(depth, var, K_TEST, T)
    np.testing.assert_allclose(rm.logodds, ref, atol=2e-4)
    assert st.cells_changed > 500
    # nothing outside the frustum block changed
    mask = np.ones(spec.shape, bool)
    mask[st.block] = False
    np.testing.assert_array_equal(rm.logodds[mask], logit(prior.astype(np.float64)).astype(np.float32)[mask])


def test_pixels_without_depth_leave_cells_unchanged_and_sky_clears():
    spec, wall, T, rm = wall_setup(prior=0.5)
    l_before = rm.logodds.copy()
    rm.update(np.full((H_TEST, W_TEST), np.nan), np.full((H_TEST, W_TEST), 0.01), K_TEST, T)
    rm.update(np.full((H_TEST, W_TEST), 40.0), np.full((H_TEST, W_TEST), np.nan), K_TEST, T)
    rm.update(np.full((H_TEST, W_TEST), 40.0), np.full((H_TEST, W_TEST), 30.0**2), K_TEST, T)  # σ too large
    np.testing.assert_array_equal(rm.logodds, l_before)
    rm.update(np.full((H_TEST, W_TEST), np.inf), np.full((H_TEST, W_TEST), 1.0), K_TEST, T)  # sky
    xx, yy, zz = centres(spec)
    inview = (np.abs(yy) < 0.8 * xx) & (np.abs(zz) < 0.6 * xx) & (xx > 2)
    np.testing.assert_allclose(rm.probability()[inview], rm.r_clamp[0], atol=1e-4)  # free, at the clamp


@pytest.mark.parametrize("engine", ["numba", "numpy"])
def test_pose_uncertainty_softens_the_update(engine):
    spec, wall, _, _ = wall_setup()
    T = look_at((0.13, 0.37, 0.21), (1.0, 0.3711, 0.2107))  # off the cell lattice: no rounding ties
    depth = render_depth(T, [wall])
    var = np.full(depth.shape, 0.1**2)
    kw = dict(r_clamp=(1e-4, 1 - 1e-4), sensor=SensorModel(p_clamp=(1e-4, 1 - 1e-4), footprint=False))
    sharp, soft = ENGINES[engine](spec, 0.3, **kw), ENGINES[engine](spec, 0.3, **kw)
    sharp.update(depth, var, K_TEST, T, pose_sigma=0.0)
    cov = np.diag([1.0, 1.0, 1.0, 1e-4, 1e-4, 1e-4])
    soft.update(depth, var, K_TEST, T, pose_sigma=cov)
    xx, yy, zz = centres(spec)
    cell = (xx == 39.0) & (np.abs(yy) < 5) & (np.abs(zz) < 5)  # 1 m in front of the wall
    assert np.all(soft.probability()[cell] > sharp.probability()[cell] + 0.05)
    # the projected variance is the same in both engines
    twin = ENGINES["numpy" if engine == "numba" else "numba"](spec, 0.3, **kw)
    twin.update(depth, var, K_TEST, T, pose_sigma=cov)
    np.testing.assert_allclose(twin.logodds, soft.logodds, atol=2e-4)


def test_new_obstacle_where_the_map_said_free_is_detected_within_a_few_frames():
    spec = cell_grid(-4.0, -30.0, 0.0, 40, 30, 15)
    eye, target = (0.0, 0.0, 20.0), (60.0, 0.0, 0.0)

    def run(r_clamp):
        rm = RiskMap(spec, 0.5, r_clamp=r_clamp)
        T = look_at(eye, target)
        var = np.full((H_TEST, W_TEST), 0.2**2)
        empty = render_depth(T, [], ground_z=0.0)
        for _ in range(30):
            rm.update(empty, var, K_TEST, T)
        box = (30.0, -4.0, 0.0, 36.0, 4.0, 16.0)
        k, i, j = spec.world_to_index(np.array([31.0, 0.0, 9.0]))
        assert rm.probability()[k, i, j] < 0.13  # the map says free
        with_box = render_depth(T, [box], ground_z=0.0)
        for n in range(1, 31):
            rm.update(with_box, var, K_TEST, T)
            if rm.probability()[k, i, j] > 0.8:
                return n
        return 99

    fast = run((0.1192, 0.971))
    assert fast <= 3
    assert run((1e-6, 1 - 1e-6)) >= 3 * fast  # without the clamp the same map is much slower to react


# ---------------------------------------------------------------------------------------
# prior and grid extent
# ---------------------------------------------------------------------------------------


def test_dem_prior_marks_cells_under_the_terrain_occupied(tmp_path):
    # a tilted terrain plane z = 100 + 0.2 (x - x0), written as a DEM and sampled back
    west, north, res = 500000.0, 4130000.0, 1.0
    n = 200
    xs = west + (np.arange(n) + 0.5) * res
    dem = np.tile(100.0 + 0.2 * (xs - west), (n, 1)).astype(np.float32)
    path = tmp_path / "dem.tif"
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=n,
        height=n,
        count=1,
        dtype="float32",
        crs="EPSG:32610",
        transform=Affine(res, 0, west, 0, -res, north),
    ) as dst:
        dst.write(dem, 1)
    spec = GridSpec("EPSG:32610", west + 20, north - 20, 90.0, 2.0, 60, 50, 40)
    ground = dem_on_grid(path, spec.crs, spec.transform, (spec.ny, spec.nx))
    np.testing.assert_allclose(ground, np.tile(100 + 0.2 * (spec.x_centers() - west), (50, 1)), atol=1e-3)
    curve = HeightPrior()
    r0 = prior_from_dem(spec, ground, curve)
    zc = spec.z_centers()[:, None, None]
    below = zc + 1.0 <= ground[None]
    above = zc - 1.0 >= ground[None]
    assert below.sum() > 1000 and above.sum() > 1000
    assert np.all(r0[below] == pytest.approx(curve.p_under))
    h = zc - ground[None]
    np.testing.assert_allclose(r0[above], curve(h[above]), rtol=1e-5)
    assert curve(0) > curve(10) > curve(50) > curve.p_high
    # cut cells lie between, and the prior decreases up every column
    assert np.all(np.diff(r0, axis=0) <= 1e-6)
    # a flat prior without terrain
    np.testing.assert_array_equal(prior_from_dem(spec, np.full((50, 60), np.nan), flat=0.5), np.float32(0.5))


def test_grid_extent_helpers():
    route = Route("EPSG:32610", np.array([[1000.0, 2000.0], [1500.0, 2300.0]]), np.array([400.0, 420.0]))
    b = extent_around_route(route, 100.0)
    assert b == (900.0, 1900.0, 1600.0, 2400.0)
    zs = altitude_span(np.array([[250.0, 310.0]]), [400.0, 420.0], margin=20.0, reach=150.0)
    assert zs == (240.0, 440.0)  # lowest terrain minus 10 m so cells under the surface are in
    assert (
        altitude_span(np.array([[50.0]]), [400.0], reach=150.0)[0] == 250.0 - 10.0
    )  # camera cannot see deeper
    spec = make_grid("EPSG:32610", (901.0, 1901.0, 1599.0, 2399.0), (241.0, 439.0), 2.0)
    assert spec.west == 900.0 and spec.north == 2400.0 and spec.z_bottom == 240.0
    assert spec.east >= 1599.0 and spec.south <= 1901.0 and spec.z_top >= 439.0
    assert extent_around_trajectory(np.array([[0.0, 0.0, 1.0], [10.0, 5.0, 1.0]]), 50.0) == (-50, -50, 60, 55)
    with pytest.raises(InputError, match="too large"):
        make_grid("EPSG:32610", (0, 0, 1e5, 1e5), (0, 200), 1.0)
    with pytest.raises(InputError):
        RiskMap(spec, 1.0)
    # bad settings name their field
    with pytest.raises(ConfigError, match="prior"):
        RiskMap(spec, 1.0)
    with pytest.raises(ConfigError, match="cell: must be > 0 m"):
        make_grid("EPSG:32610", (0, 0, 10, 10), (0, 10), 0.0)
    with pytest.raises(ConfigError, match="corridor: must be >= 0 m"):
        extent_around_route(route, -1.0)
    with pytest.raises(ConfigError, match="r_clamp: need 0 < MIN < MAX < 1"):
        RiskMap(spec, 0.5, r_clamp=(0.9, 0.1))
    for field, bad in (("xi", dict(xi=0.0)), ("p_clamp", dict(p_clamp=(0.5, 0.2))),
                       ("max_range", dict(max_range=0.2)), ("footprint_rank", dict(footprint_rank=4))):
        with pytest.raises(ConfigError, match=f"^{field}: ") as err:
            SensorModel(**bad)
        assert err.value.field == field
    with pytest.raises(ValueError, match="centre-pixel"):
        ReferenceRiskMap(spec, 0.5)  # the numpy twin has no footprint mode


def brute_force_footprint(rm: RiskMap, depth, var, K, T, cov):
    """Per-cell twin of the footprint mode: 5 samples of the projection, the rank-th largest p."""
    spec, sm = rm.spec, rm.sensor
    l = rm.logodds.astype(np.float64).copy()
    Tinv = np.linalg.inv(T)
    R = T[:3, :3]
    P, A = R.T @ cov[:3, :3] @ R, R.T @ cov[3:, 3:] @ R
    h, w = depth.shape
    lmin, lmax = logit(np.array(rm.r_clamp))
    cvar = spec.cell**2 / 12
    offsets = [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)]
    for k in range(spec.nz):
        for i in range(spec.ny):
            for j in range(spec.nx):
                pc = Tinv[:3, :3] @ spec.index_to_world([k, i, j]) + Tinv[:3, 3]
                if not (sm.min_range < pc[2] < sm.max_range):
                    continue
                uc = K[0, 0] * pc[0] / pc[2] + K[0, 2]
                vc = K[1, 1] * pc[1] / pc[2] + K[1, 2]
                if not (0 <= np.floor(uc + 0.5) < w and 0 <= np.floor(vc + 0.5) < h):
                    continue
                r2 = pc @ pc
                along = pc @ P @ pc / r2
                var_lat = cvar + 0.5 * (np.trace(P) - along) + 0.5 * (np.trace(A) * r2 - pc @ A @ pc)
                a_px = np.sqrt(3 * var_lat) * K[0, 0] / pc[2]
                r0 = rm.prior[k, i, j]
                ps, used, n_hidden = [], [], 0
                for q, (du, dv) in enumerate(offsets):
                    ui, vi = int(np.floor(uc + a_px * du + 0.5)), int(np.floor(vc + a_px * dv + 0.5))
                    if not (0 <= ui < w and 0 <= vi < h):
                        continue
                    d, dvar = depth[vi, ui], var[vi, ui]
                    if not (d > 0) or not np.isfinite(dvar):
                        continue
                    sig = np.sqrt(dvar + cvar + along)
                    if (
                        sig > sm.sigma_max
                        or sig > sm.rel_sigma_max * (d if np.isfinite(d) else sm.max_range) + spec.cell
                    ):
                        continue
                    s = pc[2] - d
                    n_hidden += s > 6 * np.sqrt(sig**2 + sm.xi**2)
                    ps.append(float(sensor_model(s, sig, sm.xi, r0)))
                    used.append(q)
                if len(ps) < 3 or n_hidden == len(ps):
                    continue
                if sm.footprint_rank == 0:  # the weighted mean: centre 1/3, the others 1/6
                    p = np.average(ps, weights=[1 / 3 if q == 0 else 1 / 6 for q in used])
                else:
                    p = sorted(ps)[-sm.footprint_rank]
                p = np.clip(p, *sm.p_clamp)
                l0 = logit(r0)
                l[k, i, j] = np.clip(l[k, i, j] + logit(p) - l0, min(lmin, l0), max(lmax, l0))
    return l


def test_footprint_mode_matches_per_cell_brute_force():
    spec = cell_grid(-10.0, -20.0, 0.0, 30, 24, 12)
    rng = np.random.default_rng(2)
    prior = rng.uniform(0.1, 0.6, spec.shape).astype(np.float32)
    rm = RiskMap(spec, prior, sensor=SensorModel(xi=2.5, max_range=60.0, footprint=True))
    T = look_at((-6.0, -15.0, 18.0), (30.0, 10.0, 2.0))
    depth = render_depth(T, [(20.0, 0.0, 0.0, 26.0, 6.0, 12.0)], ground_z=1.0)
    var = (0.05 + 0.002 * np.nan_to_num(depth, posinf=0) ** 2).astype(np.float32)
    depth[100:120, 50:90] = np.nan
    cov = np.diag([0.3, 0.2, 0.1, 1e-4, 2e-4, 3e-4])
    ref = brute_force_footprint(rm, depth, var, K_TEST, T, cov)
    st = rm.update(depth, var, K_TEST, T, pose_sigma=cov)
    assert st.cells_changed > 500
    np.testing.assert_allclose(rm.logodds, ref, atol=2e-4)
    for rank in (0, 1, 3):  # the weighted mean and the other order statistics
        sensor = SensorModel(xi=2.5, max_range=60.0, footprint=True, footprint_rank=rank)
        rm = RiskMap(spec, prior, sensor=sensor)
        ref = brute_force_footprint(rm, depth, var, K_TEST, T, cov)
        rm.update(depth, var, K_TEST, T, pose_sigma=cov)
        np.testing.assert_allclose(rm.logodds, ref, atol=2e-4)


def test_too_uncertain_depth_is_no_depth():
    """Pixels whose σ exceeds sigma_max carry no information: the map is as if they were NaN."""
    spec = cell_grid(-10.0, -40.0, 0.0, 60, 40, 16, cell=2.0)
    rng = np.random.default_rng(4)
    prior = rng.uniform(0.05, 0.5, spec.shape).astype(np.float32)
    T = look_at((-8.0, -10.0, 20.0), (60.0, 5.0, 0.0))
    depth = render_depth(T, [(30.0, -6.0, 0.0, 34.0, 2.0, 14.0)], ground_z=0.0)
    depth[~np.isfinite(depth)] = 200.0  # no sky: the far cut applies
    var = (0.02 + (0.03 * depth) ** 2).astype(np.float32)
    vague = depth > 60.0
    assert 0.1 < vague.mean() < 0.9
    var[vague] = 50.0  # σ ~ 7 m > sigma_max
    cov = np.diag([0.2, 0.2, 0.1, 1e-5, 1e-5, 4e-5])
    out = []
    for d in (depth, np.where(vague, np.nan, depth)):
        rm = RiskMap(spec, prior, sensor=SensorModel(xi=3.0, max_range=150.0, sigma_max=4.0))
        st = rm.update(d, var, K_TEST, T, pose_sigma=cov)
        out.append((rm.logodds.copy(), st))
    assert out[0][1].cells_changed > 1000
    np.testing.assert_array_equal(out[0][0], out[1][0])
    # and the frustum block stops at the farthest usable surface, not at the vague ones
    assert out[0][1].block == out[1][1].block


@pytest.mark.parametrize("holes", [True, False])
def test_early_tile_tests_change_nothing(monkeypatch, holes):
    """The per-tile tests ("hidden behind every usable surface", "far in front of every
    surface") skip work, not information: the same map, bit for bit."""
    import uavnav.riskmap.map as riskmap

    spec = cell_grid(-10.0, -40.0, -40.0, 60, 40, 34, cell=2.0)
    rng = np.random.default_rng(5)
    prior = rng.uniform(0.05, 0.5, spec.shape).astype(np.float32)
    T = look_at((-8.0, -10.0, 20.0), (60.0, 5.0, 0.0))
    depth = render_depth(T, [(30.0, -6.0, 0.0, 34.0, 2.0, 14.0)], ground_z=0.0)
    var = (0.02 + (0.03 * np.where(np.isfinite(depth), depth, 0)) ** 2).astype(np.float32)
    if holes:  # (without them, most tiles take the "far in front" path)
        var[rng.random(var.shape) < 0.05] = 30.0  # some too vague pixels
        depth[rng.random(depth.shape) < 0.05] = np.nan
    cov = np.diag([0.2, 0.2, 0.1, 1e-5, 1e-5, 4e-5])
    out = {}
    for tile in (0, 8):
        monkeypatch.setattr(riskmap, "HIDDEN_TILE", tile)
        rm = RiskMap(spec, prior, sensor=SensorModel(xi=3.0, max_range=150.0))
        st = rm.update(depth, var, K_TEST, T, pose_sigma=cov)
        out[tile] = (rm.logodds.copy(), rm.observations.copy(), st)
    np.testing.assert_array_equal(out[0][0], out[8][0])
    np.testing.assert_array_equal(out[0][1], out[8][1])
    assert out[8][2].cells_changed == out[0][2].cells_changed
    # the ground hides the lower layers: most of them are never sampled
    assert out[8][2].cells_measured < 0.8 * out[0][2].cells_measured
