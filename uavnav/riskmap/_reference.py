"""The numpy twin of the risk-map update: a reference for the compiled kernel.

:class:`ReferenceRiskMap` is a :class:`~uavnav.riskmap.map.RiskMap` whose block update
is vectorised in numpy instead of compiled (:mod:`uavnav.riskmap._kernels`): the paper's
centre-pixel method only (``SensorModel(footprint=False)``), the same result to float32
rounding, about 8x slower. The tests check the two against each other.
"""

from __future__ import annotations

import numpy as np

from uavnav.riskmap.map import RiskMap, pose_terms
from uavnav.riskmap.model import update_logodds


class ReferenceRiskMap(RiskMap):
    """A :class:`~uavnav.riskmap.map.RiskMap` updated by numpy (centre pixel only); same parameters."""

    def __init__(self, spec, prior=0.5, *, sensor=None, r_clamp=(0.1192, 0.971)):
        super().__init__(spec, prior, sensor=sensor, r_clamp=r_clamp)
        if self.sensor.footprint:
            raise ValueError("the numpy twin implements the centre-pixel method only: "
                             "pass SensorModel(footprint=False)")
        # separable cell-centre coordinates
        self._xc = spec.x_centers()
        self._yc = spec.y_centers()
        self._zc = spec.z_centers()

    def _fuse_block(self, block, depth, var, K, T, far, pose_sigma) -> tuple[int, int, int]:
        """:meth:`RiskMap._fuse_block` vectorised in numpy, the centre pixel only."""
        h, w = depth.shape
        ks, is_, js = block
        sm = self.sensor
        R = T[:3, :3].astype(np.float32)
        t = T[:3, 3]
        Rt = R.T
        # camera-frame coordinates of the block's cell centres, built from separable parts
        dx = (self._xc[js] - t[0]).astype(np.float32)
        dy = (self._yc[is_] - t[1]).astype(np.float32)
        dz = (self._zc[ks] - t[2]).astype(np.float32)
        ni, nj = len(dy), len(dx)
        cam = [
            Rt[a, 2][None] * dz[:, None, None] + Rt[a, 1] * dy[None, :, None] + Rt[a, 0] * dx[None, None, :]
            for a in range(3)
        ]
        zc = cam[2]
        inview = (zc > sm.min_range) & (zc < far)
        sel = np.flatnonzero(inview)
        if sel.size == 0:
            return 0, 0, 0
        xs = cam[0].ravel()[sel]
        ys = cam[1].ravel()[sel]
        zs = zc.ravel()[sel]
        inv_z = 1.0 / zs
        u = (K[0, 0] * xs + K[0, 1] * ys) * inv_z + K[0, 2]
        v = K[1, 1] * ys * inv_z + K[1, 2]
        ui = np.rint(u).astype(np.int32)
        vi = np.rint(v).astype(np.int32)
        inimg = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        sel, xs, ys, zs, ui, vi = sel[inimg], xs[inimg], ys[inimg], zs[inimg], ui[inimg], vi[inimg]
        n_view = int(sel.size)
        pix = vi * w + ui
        d = depth.ravel()[pix].astype(np.float32)
        dv = var.ravel()[pix]
        ok = (d > 0) & np.isfinite(dv) & ~np.isnan(d)
        # variance of s: depth + pose along the ray + the cell's own extent (uniform, c²/12)
        s2 = dv + np.float32(self.spec.cell**2 / 12.0)
        s2 = s2 + self._pose_variance(pose_sigma, R, xs, ys, zs)
        sig = np.sqrt(s2)
        dfin = np.where(np.isfinite(d), d, np.float32(sm.max_range))
        ok &= (sig <= sm.sigma_max) & (sig <= sm.rel_sigma_max * dfin + self.spec.cell)
        sel, zs, d, sig = sel[ok], zs[ok], d[ok], sig[ok]
        n_meas = int(sel.size)
        if n_meas == 0:
            return n_view, 0, 0

        # flat indices into the full grid
        sp = self.spec
        kk, rem = np.divmod(sel, ni * nj)
        ii, jj = np.divmod(rem, nj)
        gidx = ((kk + ks.start) * sp.ny + (ii + is_.start)) * sp.nx + (jj + js.start)
        l_flat = self.logodds.reshape(-1)
        l0 = self._l0.reshape(-1)[gidx]
        r0 = self.prior.reshape(-1)[gidx]
        s = zs - d  # -inf where the ray saw nothing
        p = sm.probability(s, sig, r0)  # sensor model (5), clamped
        l_old = l_flat[gidx]
        l_new = update_logodds(l_old, p, r0).astype(np.float32)  # law (4)
        lmin, lmax = (np.float32(x) for x in self.logodds_clamp)
        l_new = np.clip(l_new, np.minimum(lmin, l0), np.maximum(lmax, l0))
        l_flat[gidx] = l_new
        # a cell counts as observed if it changed or was not hidden far behind the surface
        ch = np.abs(l_new - l_old) > 1e-3
        seen = (s < 3.0 * np.sqrt(sig * sig + sm.xi**2)) | ch
        o_flat = self.observations.reshape(-1)
        og = gidx[seen]
        o_flat[og] = np.minimum(o_flat[og], 65534) + 1
        return n_view, n_meas, int(np.count_nonzero(ch))

    @staticmethod
    def _pose_variance(pose_sigma, R, xs, ys, zs):
        """Variance (m²) of s from the pose at cells (xs, ys, zs) m, camera axes: along + lateral."""
        const_var, c, a = pose_terms(pose_sigma, R.astype(float))
        if not (np.trace(c) > 0 or np.trace(a) > 0):
            return np.float32(const_var)

        def quad(m):
            m = m.astype(np.float32)
            return (
                m[0, 0] * xs * xs
                + m[1, 1] * ys * ys
                + m[2, 2] * zs * zs
                + 2 * (m[0, 1] * xs * ys + m[0, 2] * xs * zs + m[1, 2] * ys * zs)
            )

        rng2 = xs * xs + ys * ys + zs * zs
        along = quad(c) / rng2
        # lateral shift of the cell centre per image axis (half the variance across the ray),
        # taken as a depth error on a surface at 45 degrees to the ray
        lateral = 0.5 * (np.float32(np.trace(c)) - along) + 0.5 * (np.float32(np.trace(a)) * rng2 - quad(a))
        return (along + lateral + np.float32(const_var)).astype(np.float32)
