"""Ground truth of a simulated flight (``FLIGHT.truth.npz``) and the :class:`Truth` API.

The file is a plain ``.npz`` (no pickles; ``numpy.load`` opens it) written with fixed
zip timestamps, so the same seed gives the same bytes. Keys:

==================  =====================  ============================================
key                 shape / dtype           meaning
==================  =====================  ============================================
stamps              (N,) f8                image times, s since the log epoch (= header.stamp)
K                   (3, 3) f8              intrinsics, pixels; ``width``, ``height`` ints
dist                (5,) f8                plumb_bob k1, k2, p1, p2, k3 of the rendered images
T_map_cam           (N, 4, 4) f8           camera optical frame -> map (x, y CRS m, z m AMSL)
T_map_base          (N, 4, 4) f8           base_link (FLU) -> map
T_base_cam          (4, 4) f8              extrinsic (the /tf_static transform)
T_enu_cam           (N, 4, 4) f8           camera -> odometry ENU frame (true, for convenience)
crs                 str                    map CRS
origin              (3,) f8                lon0, lat0 (deg), h0 (m ellipsoidal) of ``odom``
geoid_offset        f8                     N, m (ellipsoidal = orthometric + N)
terrain_z           (ny, nx) f4            terrain heights m AMSL (the DEM, nodata filled)
terrain_geo         (4,) f8                west, north, dx, dy of the terrain grid
terrain_valid       (ny, nx) bool          False where the DEM had nodata
obstacles           structured              type, kind, cx, cy, hx, hy, yaw, r, z_base, z_top
scene               (4,) f8 + sun (3,)      ambient, haze_range, max_range, shadows (0/1); sun direction
texture, exposure   str, f8                terrain texture kind, radiance gain
noise               str (JSON)              every sensor noise figure used
odom_t, odom_true   (k,), (k, 3)            odometry stamps and the true base position in ENU
gps_t, gps_true     (n,), (n, 3)            GPS stamps and true base position in ENU
==================  =====================  ============================================

True depth is not stored: :meth:`Truth.depth` re-renders it from the world (exactly
what the simulator rendered, through the distorted lens), or for another camera model
(e.g. the undistorted images' pinhole).
"""

from __future__ import annotations

import io
import json
import zipfile
from functools import cached_property

import numpy as np

from uavnav.errors import InputError
from uavnav.fileio import atomic_path
from uavnav.geo import LocalFrame
from uavnav.grid import GridSpec
from uavnav.io.dem import Heightfield
from uavnav.sim.camera import PinholeCamera
from uavnav.sim.render import Scene
from uavnav.sim.world import World


def save_npz_deterministic(path, arrays: dict) -> None:
    """Like ``numpy.savez_compressed`` but with fixed zip timestamps (byte-reproducible), atomic."""
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, buf.getvalue(), compresslevel=6)


class Truth:
    """Ground truth of one simulated flight (see module docstring for the fields)."""

    def __init__(self, *, stamps, K, width, height, T_map_cam, T_map_base, T_base_cam, crs,
                 origin: LocalFrame, world: World, noise: dict, scene_params: dict | None = None,
                 T_enu_cam=None, extra: dict | None = None, dist=(0.0,) * 5):
        self.stamps = np.asarray(stamps, float)
        self.K = np.asarray(K, float)
        self.dist = tuple(float(x) for x in dist)
        self.width = int(width)
        self.height = int(height)
        self.T_map_cam = np.asarray(T_map_cam, float)
        self.T_map_base = np.asarray(T_map_base, float)
        self.T_base_cam = np.asarray(T_base_cam, float)
        self.crs = str(crs)
        self.origin = origin
        self.geoid_offset = float(origin.geoid_offset)
        self.world = world
        self.noise = dict(noise)
        self.scene_params = dict(scene_params or {})
        self.T_enu_cam = None if T_enu_cam is None else np.asarray(T_enu_cam, float)
        self.extra = dict(extra or {})

    def __len__(self) -> int:
        return len(self.stamps)

    @property
    def camera(self) -> PinholeCamera:
        K = self.K
        return PinholeCamera(self.width, self.height, K[0, 0], K[1, 1], K[0, 2], K[1, 2], self.dist)

    @property
    def obstacles(self) -> list:
        return self.world.obstacles

    @cached_property
    def scene(self) -> Scene:
        return Scene(self.world, **self.scene_params)

    def depth(self, i: int, camera: PinholeCamera | None = None) -> np.ndarray:
        """True depth of image ``i``: (H, W) float32, metres along the optical axis, inf = sky.

        ``camera`` renders it for another camera model at the same pose (default: the
        simulated camera, lens distortion included).
        """
        return self.scene.depth(camera or self.camera, self.T_map_cam[i])

    def depth_at(self, T_map_cam: np.ndarray, camera: PinholeCamera | None = None) -> np.ndarray:
        """True depth for any camera pose (4x4 camera -> map)."""
        return self.scene.depth(camera or self.camera, T_map_cam)

    def occupancy(self, spec: GridSpec, supersample: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """(terrain_frac, obstacle_frac), each (nz, ny, nx) float32 in [0, 1]; see World.occupancy."""
        return self.world.occupancy(spec, supersample)

    def ground(self, x, y) -> np.ndarray:
        """Terrain height (m AMSL) at map x, y."""
        return self.world.terrain.height(x, y)

    # -- storage ---------------------------------------------------------------------------
    def to_arrays(self) -> dict:
        hf = self.world.terrain
        sp = self.scene_params
        out = {
            "stamps": self.stamps, "K": self.K, "dist": np.array(self.dist), "width": np.int64(self.width),
            "height": np.int64(self.height), "T_map_cam": self.T_map_cam,
            "T_map_base": self.T_map_base, "T_base_cam": self.T_base_cam,
            "crs": np.str_(self.crs),
            "origin": np.array([self.origin.lon0, self.origin.lat0, self.origin.h0]),
            "geoid_offset": np.float64(self.geoid_offset),
            "terrain_z": hf.z.astype(np.float32),
            "terrain_geo": np.array([hf.west, hf.north, hf.dx, hf.dy]),
            "terrain_valid": (np.ones(hf.z.shape, bool) if hf.valid is None else hf.valid),
            "obstacles": self.world.obstacle_records(),
            "scene": np.array([sp.get("ambient", 0.35), sp.get("haze_range", 6000.0),
                               sp.get("max_range", 8000.0), float(sp.get("shadows", False))]),
            "sun": np.asarray(sp.get("sun", (-0.45, -0.35, 0.82)), float),
            "noise": np.str_(json.dumps(self.noise, sort_keys=True)),
            "texture": np.str_(sp.get("texture", "grass")),
            "exposure": np.float64(sp.get("exposure", 1.0)),
        }
        if self.T_enu_cam is not None:
            out["T_enu_cam"] = self.T_enu_cam
        out.update(self.extra)
        return out

    def save(self, path) -> None:
        save_npz_deterministic(path, self.to_arrays())

    @classmethod
    def load(cls, path) -> Truth:
        """Read a ``*.truth.npz`` written by ``uavnav simulate``."""
        try:
            d = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read truth file {path}: {exc}") from exc
        with d:
            try:
                geo = d["terrain_geo"]
                valid = d["terrain_valid"]
                hf = Heightfield(z=d["terrain_z"].astype(np.float32), west=float(geo[0]),
                                 north=float(geo[1]), dx=float(geo[2]), dy=float(geo[3]),
                                 crs=str(d["crs"]), valid=None if valid.all() else valid)
                world = World(hf, World.obstacles_from_records(d["obstacles"]))
                o = d["origin"]
                origin = LocalFrame(float(o[0]), float(o[1]), float(o[2]), str(d["crs"]),
                                    float(d["geoid_offset"]))
                sc = d["scene"]
                scene_params = {"ambient": float(sc[0]), "haze_range": float(sc[1]),
                                "max_range": float(sc[2]), "shadows": bool(sc[3]),
                                "sun": tuple(float(v) for v in d["sun"])}
                if "texture" in d.files:
                    scene_params.update(texture=str(d["texture"]), exposure=float(d["exposure"]))
                known = {"stamps", "K", "width", "height", "T_map_cam", "T_map_base", "T_base_cam",
                         "crs", "origin", "geoid_offset", "terrain_z", "terrain_geo", "terrain_valid",
                         "obstacles", "scene", "sun", "noise", "T_enu_cam", "dist", "texture", "exposure"}
                extra = {k: d[k] for k in d.files if k not in known}
                return cls(stamps=d["stamps"], K=d["K"], width=int(d["width"]), height=int(d["height"]),
                           T_map_cam=d["T_map_cam"], T_map_base=d["T_map_base"],
                           T_base_cam=d["T_base_cam"], crs=str(d["crs"]), origin=origin, world=world,
                           noise=json.loads(str(d["noise"])), scene_params=scene_params,
                           T_enu_cam=d["T_enu_cam"] if "T_enu_cam" in d.files else None, extra=extra,
                           dist=tuple(d["dist"]) if "dist" in d.files else (0.0,) * 5)
            except KeyError as exc:
                raise InputError(f"{path} is not a uavnav truth file (missing {exc})") from exc
