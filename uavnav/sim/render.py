"""Ray-casting renderer: image and true depth of a :class:`~uavnav.sim.world.World`.

One ray per pixel centre, cast from the camera's optical centre in the map frame
(x, y metres in the CRS, z metres AMSL):

* **terrain**: ray marching over the bilinear heightfield with a conservative step.
  If the surface is L-Lipschitz (``|grad h| <= L``) and the ray is ``g`` metres above
  it, the height above ground along a unit ray ``r`` cannot drop faster than
  ``L*|r_xy| - r_z`` per metre, so a step of ``g / (L*|r_xy| - r_z)`` cannot cross the
  surface; L and the highest terrain are bounded per tile (8 x 8 cells, with their
  neighbours), and a ray above the local maximum jumps to where it could reach it.
  The first sample found below
  the surface is refined by bisection between it and the last one above
  (sub-millimetre). A ray that climbs faster than ``L`` never hits.
* **boxes** (yawed), **vertical cylinders** and **spheres** (tree crowns): analytic
  slab and quadratic tests.
* **lens**: each pixel's ray is the one the camera's plumb_bob model images there
  (:meth:`~uavnav.sim.camera.PinholeCamera.pixel_rays`), so distorted cameras render
  distorted images.

Shading: Lambertian with a directional sun plus ambient, hard cast shadows (a ray
towards the sun from each lit point, against terrain and all obstacles), albedo from a world-anchored
multi-octave value-noise texture evaluated at the 3D hit point (different per
material; octaves finer than two pixel footprints fade to their mean, so distant
surfaces do not alias; the terrain's texture kind from :data:`TEXTURES`), a little
atmospheric haze, a sky gradient where nothing is hit (depth = inf). The exposure
scales the radiance and the sensor saturates at 255 DN; the camera adds Gaussian read
noise and quantises to 8 bits.

Depth is z along the optical axis (metres), not the range along the ray.

The kernels are compiled with numba (single-threaded, cached on disk) and live in
:mod:`uavnav.sim._render`; :attr:`RenderResult.kind` holds the surface kinds of
:mod:`uavnav.sim.world` (``SKY``, ``TERRAIN``, ``BOX``, ``CYLINDER``, ``SPHERE``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uavnav.sim._render import render_kernel
from uavnav.sim.camera import PinholeCamera
from uavnav.sim.world import World

DEFAULT_SUN = (-0.45, -0.35, 0.82)  # unit-ish vector towards the sun, map frame (from the SSW-ish, high)

#: Terrain textures: patch wavelength (m), patch base and amplitude (albedo), fine wavelength
#: (m), fine octaves, fine gain, contrast stretch, block size (m, 0 = none).
TEXTURES = {
    "grass": (120.0, 0.18, 0.42, 16.0, 9, 0.72, 2.8, 0.0),   # fields and scrub (the default)
    "rock": (60.0, 0.30, 0.30, 8.0, 9, 0.80, 3.2, 0.0),      # bare rock, strong fine texture
    "snow": (200.0, 0.72, 0.12, 16.0, 9, 0.60, 0.45, 0.0),   # bright, little texture
    "urban": (40.0, 0.15, 0.55, 6.0, 8, 0.65, 1.6, 14.0),    # lots and streets in blocks
}


def sun_vector(elevation_deg: float, azimuth_deg: float) -> tuple[float, float, float]:
    """Unit vector towards the sun, map frame (x east, y north, z up), from its elevation
    above the horizon and azimuth clockwise from north, degrees."""
    e, a = np.radians(elevation_deg), np.radians(azimuth_deg)
    return (float(np.cos(e) * np.sin(a)), float(np.cos(e) * np.cos(a)), float(np.sin(e)))


def tile_bounds(z: np.ndarray, dx: float, dy: float, tile: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-tile slope bound and max height, each over the tile and its 8 neighbours."""
    from scipy.ndimage import maximum_filter

    ny, nx = z.shape
    nty, ntx = -(-(ny - 1) // tile) or 1, -(-(nx - 1) // tile) or 1
    gx = np.abs(np.diff(z, axis=1)) / dx  # (ny, nx-1)
    gy = np.abs(np.diff(z, axis=0)) / dy  # (ny-1, nx)
    lip = np.zeros((nty, ntx))
    hmax = np.zeros((nty, ntx))
    for ti in range(nty):
        i0, i1 = ti * tile, min((ti + 1) * tile + 1, ny)
        for tj in range(ntx):
            j0, j1 = tj * tile, min((tj + 1) * tile + 1, nx)
            a = gx[i0:i1, j0:max(j1 - 1, j0 + 1)]
            b = gy[i0:max(i1 - 1, i0 + 1), j0:j1]
            lip[ti, tj] = np.hypot(a.max() if a.size else 0.0, b.max() if b.size else 0.0)
            hmax[ti, tj] = z[i0:i1, j0:j1].max()
    lip = maximum_filter(lip, size=3, mode="nearest") * 1.01 + 1e-6
    hmax = maximum_filter(hmax, size=3, mode="nearest") + 0.01
    return lip, hmax



@dataclass
class RenderResult:
    """Output of :meth:`Scene.render`.

    image : (H, W) uint8 (noisy, quantised) or None; radiance : (H, W) float32 noise-free
    intensity in DN (0-255 scale) or None; depth : (H, W) float32 metres along the optical
    axis (inf for sky); kind : (H, W) uint8, the surface hit (:data:`uavnav.sim.world.SKY` 0,
    ``TERRAIN`` 1, ``BOX`` 2, ``CYLINDER`` 3, ``SPHERE`` 4).
    """

    image: np.ndarray | None
    radiance: np.ndarray | None
    depth: np.ndarray
    kind: np.ndarray


class Scene:
    """A :class:`World` packed for the ray caster.

    Parameters
    ----------
    world : World
        Terrain and obstacles (map frame).
    sun : (3,) float
        Direction towards the sun, map frame (normalised here).
    ambient : float
        Ambient fraction of the illumination, 0-1.
    haze_range : float
        e-folding distance of the atmospheric haze, metres.
    max_range : float
        Rays longer than this (metres) see sky.
    shadows : bool
        Cast shadows (terrain and obstacles) from the sun: a second ray per lit pixel.
    texture : str
        Terrain texture kind, a key of :data:`TEXTURES`.
    exposure : float
        Radiance gain before the sensor saturates at 255 DN (1 = nominal).
    """

    def __init__(self, world: World, sun=DEFAULT_SUN, ambient: float = 0.35,
                 haze_range: float = 6000.0, max_range: float = 8000.0, shadows: bool = True,
                 texture: str = "grass", exposure: float = 1.0):
        if texture not in TEXTURES:
            raise ValueError(f"texture must be one of {', '.join(TEXTURES)}")
        hf = world.terrain
        self.world = world
        self.z = np.ascontiguousarray(hf.z, dtype=np.float64)
        self.x0 = hf.west + 0.5 * hf.dx
        self.y0 = hf.north - 0.5 * hf.dy
        self.dx, self.dy = float(hf.dx), float(hf.dy)
        # Conservative Lipschitz bound (+1 %) for the marching step.
        self.lip = 1.01 * hf.max_slope() + 1e-6
        self.zmax = float(self.z.max()) + 0.01
        self.tile = 8
        self.tile_lip, self.tile_max = tile_bounds(self.z, self.dx, self.dy, self.tile)
        self.bounds = (hf.west, hf.east, hf.south, hf.north)
        # A stable id per obstacle (last column) seeds its texture, whatever the culling keeps.
        b = world.box_array()
        c = world.cylinder_array()
        self.boxes = np.ascontiguousarray(np.column_stack([b, np.arange(len(b), dtype=float)]))
        self.cyls = np.ascontiguousarray(np.column_stack([c, 1000.0 + np.arange(len(c), dtype=float)]))
        sp = world.sphere_array()
        self.sphs = np.ascontiguousarray(np.column_stack([sp, 2000.0 + np.arange(len(sp), dtype=float)]))
        self.texture = texture
        self.tex = np.array(TEXTURES[texture], dtype=np.float64)
        self.exposure = float(exposure)
        self._rays: dict = {}
        s = np.asarray(sun, float)
        self.sun = s / np.linalg.norm(s)
        self.ambient = float(ambient)
        self.haze_range = float(haze_range)
        self.max_range = float(max_range)
        self.shadows = bool(shadows)

    def _cull(self, o: np.ndarray, fwd: np.ndarray):
        """Drop obstacles entirely behind the camera (cheap per-frame culling)."""
        b, c, sp = self.boxes, self.cyls, self.sphs
        if len(b):
            rad = np.hypot(b[:, 2], b[:, 3]) + (b[:, 7] - b[:, 6])
            d = ((b[:, 0] - o[0]) * fwd[0] + (b[:, 1] - o[1]) * fwd[1]
                 + (0.5 * (b[:, 6] + b[:, 7]) - o[2]) * fwd[2])
            b = b[d > -rad]
        if len(c):
            rad = c[:, 2] + (c[:, 4] - c[:, 3])
            d = ((c[:, 0] - o[0]) * fwd[0] + (c[:, 1] - o[1]) * fwd[1]
                 + (0.5 * (c[:, 3] + c[:, 4]) - o[2]) * fwd[2])
            c = c[d > -rad]
        if len(sp):
            d = (sp[:, 0] - o[0]) * fwd[0] + (sp[:, 1] - o[1]) * fwd[1] + (sp[:, 2] - o[2]) * fwd[2]
            sp = sp[d > -sp[:, 3]]
        return np.ascontiguousarray(b), np.ascontiguousarray(c), np.ascontiguousarray(sp)

    def rays(self, camera: PinholeCamera) -> np.ndarray:
        """(H, W, 2) normalised ray directions (x/z, y/z) of ``camera``'s pixels (cached)."""
        if camera not in self._rays:
            self._rays[camera] = np.ascontiguousarray(camera.pixel_rays()[..., :2])
        return self._rays[camera]

    def render(self, camera: PinholeCamera, T_map_cam: np.ndarray, noise_sigma: float = 2.0,
               rng: np.random.Generator | None = None, shade: bool = True) -> RenderResult:
        """Ray-cast one frame.

        Parameters
        ----------
        camera : PinholeCamera
            Intrinsics.
        T_map_cam : (4, 4)
            Camera optical frame -> map frame.
        noise_sigma : float
            Standard deviation of the Gaussian read noise, DN (8-bit scale); 0 = none.
        rng : numpy Generator
            Noise source (required for a noisy image; ``None`` skips the noisy image).
        shade : bool
            False renders depth only (faster; ``image`` and ``radiance`` are None).
        """
        T = np.asarray(T_map_cam, dtype=np.float64)
        R = np.ascontiguousarray(T[:3, :3])
        o = np.ascontiguousarray(T[:3, 3])
        h, w = camera.height, camera.width
        img = np.zeros((h, w), np.float32)
        depth = np.empty((h, w), np.float32)
        kind = np.zeros((h, w), np.uint8)
        boxes, cyls, sphs = self._cull(o, R[:, 2])
        xmin, xmax, ymin, ymax = self.bounds
        render_kernel(R, o, self.rays(camera), 1.0 / camera.fx, self.z, self.x0, self.y0,
                      self.dx, self.dy, self.lip, self.zmax, xmin, xmax, ymin, ymax,
                      self.tile_lip, self.tile_max, self.tile, boxes, cyls, sphs,
                      self.boxes, self.cyls, self.sphs, self.sun, self.ambient, self.exposure, self.tex,
                      self.haze_range, self.max_range, shade, self.shadows, img, depth, kind)
        if not shade:
            return RenderResult(None, None, depth, kind)
        image = None
        if rng is not None:
            noisy = img + (rng.standard_normal(img.shape).astype(np.float32) * noise_sigma
                           if noise_sigma > 0 else 0.0)
            image = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        return RenderResult(image, img, depth, kind)

    def depth(self, camera: PinholeCamera, T_map_cam: np.ndarray) -> np.ndarray:
        """True depth (H, W) float32, metres along the optical axis, inf where nothing is hit."""
        return self.render(camera, T_map_cam, shade=False).depth
