"""Simulator renderer and world: analytic cases, flow consistency, occupancy."""

import numpy as np
import pytest

from uavnav.grid import GridSpec
from uavnav.io.dem import Heightfield
from uavnav.sim.camera import PinholeCamera, base_to_camera, look_at
from uavnav.sim.render import Scene
from uavnav.sim.world import BOX, CYLINDER, SKY, TERRAIN, Box, Cylinder, World

W0, N0 = 560000.0, 4130000.0  # a corner in UTM 10N


def plane_world(nx=200, ny=200, cell=5.0, a=0.0, b=0.0, c=100.0, obstacles=()):
    """Heightfield sampling the plane z = a*(x-W0) + b*(y-N0) + c (bilinear interpolation is exact)."""
    x = W0 + (np.arange(nx) + 0.5) * cell
    y = N0 - (np.arange(ny) + 0.5) * cell
    z = a * (x[None, :] - W0) + b * (y[:, None] - N0) + c
    hf = Heightfield(z.astype(np.float32), W0, N0, cell, cell, "EPSG:32610")
    return World(hf, list(obstacles))


def rays_map(cam, T):
    d = cam.pixel_rays()
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return d @ T[:3, :3].T, d[..., 2]


CAM = PinholeCamera.from_hfov(96, 72, 70.0)


def test_flat_plane_depth_matches_geometry():
    world = plane_world(c=100.0)
    eye = np.array([W0 + 500.0, N0 - 500.0, 160.0])
    T = look_at(eye, eye + np.array([0.0, 100.0, -45.0]))
    res = Scene(world).render(CAM, T, shade=False)
    r, cz = rays_map(CAM, T)
    with np.errstate(divide="ignore"):
        t = (eye[2] - 100.0) / -r[..., 2]
    hit = (r[..., 2] < 0) & (t * np.hypot(r[..., 0], r[..., 1]) < 450.0)  # stays inside the grid
    assert hit.mean() > 0.5
    expected = t * cz
    np.testing.assert_allclose(res.depth[hit], expected[hit], rtol=0, atol=2e-3)
    assert np.all(res.kind[hit] == TERRAIN)
    # Rays above the horizon see sky, with infinite depth.
    up = r[..., 2] > 0
    assert up.any() and np.all(np.isinf(res.depth[up])) and np.all(res.kind[up] == SKY)


def test_sloped_plane_depth_matches_geometry():
    # A 35-degree slope exercises the Lipschitz step (the ray must not tunnel through).
    a = np.tan(np.radians(35.0))
    world = plane_world(a=a, b=0.0, c=50.0)
    eye = np.array([W0 + 300.0, N0 - 500.0, 50.0 + a * 300.0 + 40.0])
    T = look_at(eye, eye + np.array([100.0, 10.0, 5.0]))  # looking up-slope, slightly upwards
    res = Scene(world).render(CAM, T, shade=False)
    r, cz = rays_map(CAM, T)
    # Plane: z = a*(x - W0) + 50; ray eye + t r.
    denom = a * r[..., 0] - r[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (eye[2] - a * (eye[0] - W0) - 50.0) / denom
    xh = eye[0] + t * r[..., 0]
    yh = eye[1] + t * r[..., 1]
    inside = (denom > 0) & (xh > W0 + 3) & (xh < W0 + 997) & (yh < N0 - 3) & (yh > N0 - 997)
    assert inside.mean() > 0.8
    np.testing.assert_allclose(res.depth[inside], (t * cz)[inside], rtol=0, atol=2e-3)


def test_box_face_at_known_distance():
    # Camera looking north, horizontally, at the south face of a box 40 m away.
    world = plane_world(c=0.0, obstacles=[Box(W0 + 500.0, N0 - 400.0, 10.0, 5.0, 0.0, -1.0, 60.0)])
    eye = np.array([W0 + 500.0, N0 - 445.0, 20.0])
    T = look_at(eye, eye + np.array([0.0, 1.0, 0.0]))
    res = Scene(world).render(CAM, T, shade=False)
    # South face at y = N0 - 405: depth 40 m on the whole face (perpendicular to the axis).
    D = 40.0
    u = np.arange(CAM.width)
    v = np.arange(CAM.height)
    x = (u - CAM.cx) / CAM.fx * D  # metres right of the axis on the face plane
    y = (v - CAM.cy) / CAM.fy * D  # metres below the axis
    on_face = (np.abs(x)[None, :] < 10.0 - 0.3) & ((20.0 - y)[:, None] < 60.0 - 0.3) & \
              ((20.0 - y)[:, None] > 0.3)
    assert on_face.sum() > 100
    assert np.all(res.kind[on_face] == BOX)
    np.testing.assert_allclose(res.depth[on_face], D, atol=1e-6)
    off = np.abs(x)[None, :] > 10.0 + 0.3
    assert np.all(res.kind[np.broadcast_to(off, res.kind.shape)] != BOX)


def test_yawed_box_corner_distance():
    # A square box yawed 45 deg shows a vertical edge to the camera, 50 - h*sqrt(2) m away;
    # its two faces run back at +-45 deg to the side corners at x = +-h*sqrt(2), z = 50.
    h = 5.0
    world = plane_world(c=0.0, obstacles=[Box(W0 + 500.0, N0 - 400.0, h, h, np.pi / 4, -1.0, 60.0)])
    eye = np.array([W0 + 500.0, N0 - 450.0, 20.0])
    T = look_at(eye, eye + np.array([0.0, 1.0, 0.0]))
    res = Scene(world).render(CAM, T, shade=False)
    row = int(CAM.cy)
    a = (np.arange(CAM.width) - CAM.cx) / CAM.fx
    d0 = 50.0 - h * np.sqrt(2.0)
    s = d0 / (1.0 - np.abs(a))  # ray (a s, s) meets z - d0 = |x|
    vis = np.abs(a * s) < h * np.sqrt(2.0) * 0.97
    assert vis.sum() >= 4
    np.testing.assert_allclose(res.depth[row, vis], s[vis], atol=1e-6)
    assert np.all(res.kind[row, ~vis & (np.abs(a) * 50 > h * np.sqrt(2) * 1.03)] != BOX)


def test_cylinder_side_on():
    r, D = 3.0, 30.0
    world = plane_world(c=0.0, obstacles=[Cylinder(W0 + 500.0, N0 - 400.0, r, -1.0, 50.0)])
    eye = np.array([W0 + 500.0, N0 - 400.0 - D, 20.0])
    T = look_at(eye, eye + np.array([0.0, 1.0, 0.0]))
    res = Scene(world).render(CAM, T, shade=False)
    row = int(CAM.cy)
    a = (np.arange(CAM.width) - CAM.cx) / CAM.fx
    # Ray (a s, s) in the horizontal plane meets x^2 + (z - D)^2 = r^2.
    A = a**2 + 1.0
    disc = D**2 - A * (D**2 - r**2)
    vis = disc > 1e-3
    s = (D - np.sqrt(np.where(vis, disc, 0.0))) / A
    assert vis.sum() >= 5
    assert np.all(res.kind[row, vis] == CYLINDER)
    np.testing.assert_allclose(res.depth[row, vis], s[vis], atol=1e-6)
    # Silhouette: |a| < r / sqrt(D^2 - r^2), nothing of the cylinder outside it.
    assert np.all(res.kind[row, ~vis] != CYLINDER)
    # The top cap is seen from above as a disc at depth (eye z - top) along a vertical axis.
    T2 = look_at([W0 + 500.0, N0 - 400.0, 80.0], [W0 + 500.0, N0 - 400.0, 0.0])
    res2 = Scene(world).render(CAM, T2, shade=False)
    assert res2.kind[int(CAM.cy), int(CAM.cx)] == CYLINDER
    assert res2.depth[int(CAM.cy), int(CAM.cx)] == pytest.approx(30.0, abs=1e-6)


def _bilinear(img, u, v):
    h, w = img.shape
    u0 = np.clip(np.floor(u).astype(int), 0, w - 2)
    v0 = np.clip(np.floor(v).astype(int), 0, h - 2)
    fu, fv = u - u0, v - v0
    return ((img[v0, u0] * (1 - fu) + img[v0, u0 + 1] * fu) * (1 - fv)
            + (img[v0 + 1, u0] * (1 - fu) + img[v0 + 1, u0 + 1] * fu) * fv)


def _flow_world():
    rng = np.random.default_rng(3)
    from uavnav.sim.terrain import fractal_terrain

    z = fractal_terrain(160, 160, 5.0, seed=5, relief=60.0, base=100.0)
    hf = Heightfield(z, W0, N0, 5.0, 5.0, "EPSG:32610")
    obs = [Box(W0 + 420.0, N0 - 330.0, 8.0, 6.0, 0.3, 90.0, float(hf.height(W0 + 420, N0 - 330)) + 15.0),
           Cylinder(W0 + 380.0, N0 - 300.0, 3.0, 90.0, float(hf.height(W0 + 380, N0 - 300)) + 20.0)]
    del rng
    return World(hf, obs)


def test_flow_consistency_true_depth_and_pose_predict_next_frame():
    world = _flow_world()
    scene = Scene(world)
    cam = PinholeCamera.from_hfov(160, 120, 70.0)
    Tb = base_to_camera(25.0)

    def pose(x, y, yaw):
        from scipy.spatial.transform import Rotation

        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("ZYX", [yaw, 0.03, -0.02]).as_matrix()
        T[:3, 3] = [x, y, float(world.terrain.height(x, y)) + 25.0]
        return T @ Tb

    T1 = pose(W0 + 400.0, N0 - 400.0, np.radians(80.0))
    T2 = pose(W0 + 400.2, N0 - 399.1, np.radians(81.0))  # 0.9 m forward, 1 deg of yaw
    r1 = scene.render(cam, T1, rng=np.random.default_rng(0))
    r2 = scene.render(cam, T2, rng=np.random.default_rng(1))

    def residual(T2_assumed):
        vv, uu = np.mgrid[0:cam.height, 0:cam.width]
        ok = np.isfinite(r1.depth)
        p_cam1 = cam.backproject(np.stack([uu, vv], -1)[ok], r1.depth[ok])
        p_map = p_cam1 @ T1[:3, :3].T + T1[:3, 3]
        Tinv = np.linalg.inv(T2_assumed)
        p_cam2 = p_map @ Tinv[:3, :3].T + Tinv[:3, 3]
        uv2, z2 = cam.project(p_cam2)
        inside = ((uv2[:, 0] > 1) & (uv2[:, 0] < cam.width - 2)
                  & (uv2[:, 1] > 1) & (uv2[:, 1] < cam.height - 2))
        # Visible in frame 2: its true depth there agrees (not occluded).
        d2 = _bilinear(np.where(np.isfinite(r2.depth), r2.depth, 1e6), uv2[:, 0], uv2[:, 1])
        vis = inside & (np.abs(d2 - z2) < 0.01 * z2 + 0.05)
        pred = _bilinear(r2.radiance, uv2[vis, 0], uv2[vis, 1])
        pred_noisy = _bilinear(r2.image.astype(float), uv2[vis, 0], uv2[vis, 1])
        err = np.abs(pred - r1.radiance[ok][vis])
        return err, np.abs(pred_noisy - r1.image[ok][vis].astype(float)), vis.mean()

    err, err_noisy, frac = residual(T2)
    assert frac > 0.8
    # Noise-free radiance: small photometric error (texture is world-anchored; only
    # resampling and the view-dependent texture fade contribute).
    assert np.median(err) < 1.5
    assert np.mean(err < 5.0) > 0.95
    # With the 2 DN sensor noise on both images the error is what the noise explains.
    assert np.median(err_noisy) < 3.0
    # Negative control: a pose 0.3 m off makes the prediction clearly worse.
    Tw = T2.copy()
    Tw[:3, 3] += [0.3, 0.0, 0.0]
    err_w, _, _ = residual(Tw)
    assert np.median(err_w) > 2.5 * np.median(err)


def test_terrain_occupancy_on_a_plane():
    world = plane_world(c=103.0)
    spec = GridSpec("EPSG:32610", W0 + 100.0, N0 - 100.0, 90.0, 2.0, 5, 4, 10)
    terr, obst = world.occupancy(spec, supersample=2)
    zlo = 90.0 + 2.0 * np.arange(10)
    expected = np.clip((103.0 - zlo) / 2.0, 0, 1)  # 1 up to 102, 0.5 for [102, 104), 0 above
    np.testing.assert_allclose(terr[:, 0, 0], expected, atol=1e-6)
    assert np.all(obst == 0)


def test_obstacle_occupancy_of_aligned_box_and_cylinder():
    # Box covering cells exactly: x in [W0+100, W0+108), y in [N0-108, N0-100), z in [90, 96).
    box = Box(W0 + 104.0, N0 - 104.0, 4.0, 4.0, 0.0, 90.0, 95.0)
    world = plane_world(c=0.0, obstacles=[box])
    spec = GridSpec("EPSG:32610", W0 + 100.0, N0 - 100.0, 90.0, 2.0, 6, 6, 4)
    _, obst = world.occupancy(spec, supersample=4)
    assert np.all(obst[:2, :4, :4] == 1.0)
    np.testing.assert_allclose(obst[2, :4, :4], 0.5)  # top at 95 halves layer [94, 96)
    assert np.all(obst[:, 4:, :] == 0) and np.all(obst[:, :, 4:] == 0) and np.all(obst[3] == 0)
    # Cylinder: the occupied volume approaches pi r^2 h with supersampling.
    cyl = Cylinder(W0 + 110.0, N0 - 110.0, 3.0, 90.0, 96.0)
    w2 = plane_world(c=0.0, obstacles=[cyl])
    spec2 = GridSpec("EPSG:32610", W0 + 100.0, N0 - 100.0, 90.0, 1.0, 20, 20, 8)
    _, o2 = w2.occupancy(spec2, supersample=8)
    vol = o2.sum() * 1.0
    assert vol == pytest.approx(np.pi * 9.0 * 6.0, rel=0.02)


def test_obstacle_texture_is_anchored_whatever_the_culling():
    # The same cylinder B seen from the same pose must look the same whether the other
    # obstacle A is culled (behind the camera) or kept (ahead, outside the view).
    eye = np.array([W0 + 500.0, N0 - 500.0, 20.0])
    T = look_at(eye, eye + np.array([0.0, 1.0, -0.2]))
    b = Cylinder(W0 + 500.0, N0 - 470.0, 3.0, -1.0, 30.0)
    behind = Cylinder(W0 + 500.0, N0 - 700.0, 2.0, -1.0, 10.0)
    aside = Cylinder(W0 + 900.0, N0 - 300.0, 2.0, -1.0, 10.0)
    r1 = Scene(plane_world(c=0.0, obstacles=[behind, b])).render(CAM, T, shade=True)
    r2 = Scene(plane_world(c=0.0, obstacles=[aside, b])).render(CAM, T, shade=True)
    on_b = r1.kind == CYLINDER
    assert on_b.sum() > 200 and np.array_equal(on_b, r2.kind == CYLINDER)
    np.testing.assert_array_equal(r1.radiance, r2.radiance)


def test_cast_shadows_match_the_geometry():
    box = Box(W0 + 500.0, N0 - 500.0, 6.0, 4.0, 0.0, -1.0, 15.0)
    world = plane_world(c=0.0, obstacles=[box])
    sun = np.array([0.5, 0.3, 0.6])
    sun /= np.linalg.norm(sun)
    kw = dict(sun=sun, ambient=0.35, haze_range=1e12)
    T = look_at([W0 + 480.0, N0 - 520.0, 80.0], [W0 + 495.0, N0 - 505.0, 0.0])
    lit = Scene(world, shadows=False, **kw).render(CAM, T)
    sh = Scene(world, shadows=True, **kw).render(CAM, T)
    ground = lit.kind == TERRAIN
    # Ground point of each pixel, then an analytic slab test of the ray towards the sun.
    r, cz = rays_map(CAM, T)
    p = T[:3, 3] + r * (lit.depth / cz)[..., None]
    lo = np.array([box.cx - box.hx, box.cy - box.hy, box.z_base])
    hi = np.array([box.cx + box.hx, box.cy + box.hy, box.z_top])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - p) / sun, (hi - p) / sun
    tn = np.minimum(t1, t2).max(axis=-1)
    tf = np.maximum(t1, t2).min(axis=-1)
    shadowed = (tn < tf) & (tf > 0)
    assert (ground & shadowed).sum() > 100 and (ground & ~shadowed).sum() > 100
    ratio = sh.radiance[ground] / lit.radiance[ground]
    expected = np.where(shadowed[ground], 0.35 / (0.35 + 0.65 * sun[2]), 1.0)
    assert np.mean(np.abs(ratio - expected) < 1e-4) > 0.995
