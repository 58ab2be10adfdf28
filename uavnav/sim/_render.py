"""Numba kernels of the ray caster (:mod:`uavnav.sim.render`); single-threaded, cached on disk.

Terrain ray marching with a conservative Lipschitz step and bisection, analytic box and
cylinder tests, the world-anchored value-noise texture, Lambertian shading with cast
shadows and haze; see :mod:`uavnav.sim.render` for the method. Map frame: x, y metres in
the CRS, z metres AMSL.
"""

import numba as nb
import numpy as np

from uavnav.sim.world import BOX, CYLINDER, SKY, SPHERE, TERRAIN


@nb.njit(cache=True, inline="always")
def _terrain_h(z, x0, y0, dx, dy, x, y):
    ny, nx = z.shape
    u = (x - x0) / dx
    v = (y0 - y) / dy
    if u < 0.0:
        u = 0.0
    elif u > nx - 1.0:
        u = nx - 1.0
    if v < 0.0:
        v = 0.0
    elif v > ny - 1.0:
        v = ny - 1.0
    j = int(u)
    i = int(v)
    if j > nx - 2:
        j = nx - 2
    if i > ny - 2:
        i = ny - 2
    fu = u - j
    fv = v - i
    a = z[i, j] * (1.0 - fu) + z[i, j + 1] * fu
    b = z[i + 1, j] * (1.0 - fu) + z[i + 1, j + 1] * fu
    return a * (1.0 - fv) + b * fv


@nb.njit(cache=True, inline="always")
def _slab(o, r, lo, hi, t0, t1):
    """The ray interval [t0, t1] clipped to the slab lo <= o + t r <= hi ((inf, -inf): missed)."""
    if abs(r) < 1e-12:
        if o < lo or o > hi:
            return np.inf, -np.inf
        return t0, t1
    ta = (lo - o) / r
    tb = (hi - o) / r
    if ta > tb:
        ta, tb = tb, ta
    return max(t0, ta), min(t1, tb)


@nb.njit(cache=True)
def _march(z, x0, y0, dx, dy, lip, zmax, xmin, xmax, ymin, ymax, tile_lip, tile_max, tile,
           ox, oy, oz, rx, ry, rz, tlimit):
    """Range (m) to the first terrain hit along the unit ray, or inf.

    ``tile_lip`` / ``tile_max`` hold, per tile of ``tile`` x ``tile`` cells, the slope bound
    and the highest sample over the tile and its 8 neighbours: from any point of a tile a
    horizontal move of ``tile`` cells stays inside that neighbourhood, so both bounds hold
    along the whole step.
    """
    t0, t1 = _slab(ox, rx, xmin, xmax, 0.0, tlimit)
    t0, t1 = _slab(oy, ry, ymin, ymax, t0, t1)
    if oz > zmax:
        if rz >= 0.0:
            return np.inf
        t0 = max(t0, (zmax - oz) / rz)
    elif rz > 0.0:
        t1 = min(t1, (zmax - oz) / rz)
    if t0 > t1:
        return np.inf
    hxy = np.sqrt(rx * rx + ry * ry)
    if lip * hxy - rz <= 0.0:
        return np.inf  # climbs faster than the steepest slope anywhere
    ny, nx = z.shape
    nty, ntx = tile_lip.shape
    reach = tile * min(dx, dy)
    fine = 0.05 * min(dx, dy)
    smax = reach / hxy if hxy > 1e-9 else np.inf
    t = t0
    g = oz + t * rz - _terrain_h(z, x0, y0, dx, dy, ox + t * rx, oy + t * ry)
    if g <= 0.0:
        return t
    while True:
        px = ox + t * rx
        py = oy + t * ry
        pz = oz + t * rz
        u = (px - x0) / dx
        v = (y0 - py) / dy
        tj = int(min(max(u, 0.0), nx - 1.0)) // tile
        ti = int(min(max(v, 0.0), ny - 1.0)) // tile
        if tj >= ntx:
            tj = ntx - 1
        if ti >= nty:
            ti = nty - 1
        lloc = tile_lip[ti, tj]
        hloc = tile_max[ti, tj]
        denom = lloc * hxy - rz
        step = smax if denom <= 0.0 else g / denom
        if pz > hloc:
            s2 = smax if rz >= 0.0 else (pz - hloc) / (-rz)
            if s2 > step:
                step = s2
        if step > smax:
            step = smax
        # Near the surface, fixed small steps (a twentieth of a cell) and then bisection:
        # a crest is missed only by rays grazing it by less than ~slope * step.
        ms = fine + 5e-5 * t
        if step < ms:
            step = ms
        tn = t + step
        last = False
        if tn >= t1:
            tn = t1
            last = True
        gn = oz + tn * rz - _terrain_h(z, x0, y0, dx, dy, ox + tn * rx, oy + tn * ry)
        if gn <= 0.0:
            a, b, ga, gb = t, tn, g, gn
            for _ in range(48):
                if b - a < 2e-4:
                    break
                m = 0.5 * (a + b)
                gm = oz + m * rz - _terrain_h(z, x0, y0, dx, dy, ox + m * rx, oy + m * ry)
                if gm > 0.0:
                    a, ga = m, gm
                else:
                    b, gb = m, gm
            return a + (b - a) * ga / (ga - gb) if ga > gb else b
        if last:
            return np.inf
        t = tn
        g = gn



@nb.njit(cache=True, inline="always")
def _hash3(ix, iy, iz, seed):
    h = (ix * 374761393 + iy * 668265263 + iz * 1440662683 + seed * 1274126177) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = ((h ^ (h >> 16)) * 2246822519) & 0xFFFFFFFF
    h = h ^ (h >> 13)
    return h / 4294967296.0


@nb.njit(cache=True)
def _value_noise(x, y, z, seed):
    """Trilinear value noise with smoothstep fade, values in [0, 1)."""
    fx = np.floor(x)
    fy = np.floor(y)
    fz = np.floor(z)
    ix = np.int64(fx)
    iy = np.int64(fy)
    iz = np.int64(fz)
    tx = x - fx
    ty = y - fy
    tz = z - fz
    tx = tx * tx * (3.0 - 2.0 * tx)
    ty = ty * ty * (3.0 - 2.0 * ty)
    tz = tz * tz * (3.0 - 2.0 * tz)
    c000 = _hash3(ix, iy, iz, seed)
    c100 = _hash3(ix + 1, iy, iz, seed)
    c010 = _hash3(ix, iy + 1, iz, seed)
    c110 = _hash3(ix + 1, iy + 1, iz, seed)
    c001 = _hash3(ix, iy, iz + 1, seed)
    c101 = _hash3(ix + 1, iy, iz + 1, seed)
    c011 = _hash3(ix, iy + 1, iz + 1, seed)
    c111 = _hash3(ix + 1, iy + 1, iz + 1, seed)
    a = (c000 * (1 - tx) + c100 * tx) * (1 - ty) + (c010 * (1 - tx) + c110 * tx) * ty
    b = (c001 * (1 - tx) + c101 * tx) * (1 - ty) + (c011 * (1 - tx) + c111 * tx) * ty
    return a * (1 - tz) + b * tz


@nb.njit(cache=True)
def _fbm(x, y, z, wl0, n_oct, gain, footprint, seed):
    """Multi-octave value noise in [0, 1]: wavelengths wl0, wl0/2, ... (metres).

    Octaves with a wavelength under ~2 pixel footprints fade to their mean (0.5).
    """
    total = 0.0
    wsum = 0.0
    amp = 1.0
    wl = wl0
    for o in range(n_oct):
        fade = (wl / footprint - 2.0) * 0.5
        if fade > 1.0:
            fade = 1.0
        n = 0.5
        if fade > 0.0:
            n = fade * _value_noise(x / wl + 17.3 * o, y / wl - 9.1 * o, z / wl + 3.7 * o, seed + o) \
                + (1.0 - fade) * 0.5
        total += amp * n
        wsum += amp
        amp *= gain
        wl *= 0.5
    return total / wsum


@nb.njit(cache=True, inline="always")
def _stretch(n, gain):
    """Contrast stretch of a [0, 1] noise value about its mean, kept in [0.1, 1.9]."""
    v = 1.0 + gain * 2.0 * (n - 0.5)
    if v < 0.1:
        return 0.1
    if v > 1.9:
        return 1.9
    return v


@nb.njit(cache=True)
def _albedo(kind, mat, obj, px, py, pz, nz, footprint, tex):
    """Surface reflectance in (0, 1) from the material and a world-anchored texture.

    ``tex`` (terrain texture, :data:`uavnav.sim.render.TEXTURES`): patch wavelength (m),
    patch base and amplitude, fine wavelength (m), fine octaves and gain, contrast
    stretch, block size (m; > 0 quantises the patch layer into blocks: urban lots).
    """
    # Shift coordinates so the hash sees moderate integers (UTM coordinates are ~1e6 m).
    qx = px - 500000.0
    qy = py - 4000000.0
    if kind == TERRAIN:
        bx, by, bz, bf = qx, qy, pz, footprint
        if tex[7] > 0.0:  # lots and streets: the patch layer constant per block
            bx = (np.floor(qx / tex[7]) + 0.5) * tex[7]
            by = (np.floor(qy / tex[7]) + 0.5) * tex[7]
            bz, bf = 0.0, 1e-6
        patch = _fbm(bx, by, bz, tex[0], 3, 0.5, bf, 11)
        fine = _fbm(qx, qy, pz, tex[3], int(tex[4]), tex[5], footprint, 23)
        base = tex[1] + tex[2] * patch
        if nz < 0.8:  # steep slopes: bare, lighter soil and rock
            base += 0.25 * (0.8 - nz)
        return base * _stretch(fine, tex[6])
    seed = 101 + 7 * obj
    if mat == 0:  # building: walls lighter, roof darker, panel texture
        fine = _fbm(qx, qy, pz, 4.0, 7, 0.7, footprint, seed)
        base = 0.55 if nz < 0.5 else 0.3
        return base * _stretch(fine, 2.5)
    if mat == 1:  # tree: dark foliage, strong fine texture
        fine = _fbm(qx, qy, pz, 3.0, 7, 0.8, footprint, seed)
        return 0.25 * _stretch(fine, 3.0)
    fine = _fbm(qx, qy, pz, 2.0, 6, 0.7, footprint, seed)  # pole / tower: grey metal
    return 0.45 * _stretch(fine, 2.0)


@nb.njit(cache=True)
def _obstacles(boxes, cyls, sphs, ox, oy, oz, rx, ry, rz, tbest):
    """Nearest obstacle hit: (t, kind, stable id, material, nx, ny, nz).

    ``boxes`` rows: cx, cy, hx, hy, cos yaw, sin yaw, z_base, z_top, material, id;
    ``cyls`` rows: cx, cy, r, z_base, z_top, material, id; ``sphs`` rows: cx, cy, cz, r,
    material, id (the ray is a unit vector).
    """
    kind = SKY
    idx = -1
    mat = -1
    nxo = 0.0
    nyo = 0.0
    nzo = 0.0
    for b in range(boxes.shape[0]):
        cx, cy, hx, hy, c, s, zb, zt = (boxes[b, 0], boxes[b, 1], boxes[b, 2], boxes[b, 3],
                                        boxes[b, 4], boxes[b, 5], boxes[b, 6], boxes[b, 7])
        px = ox - cx
        py = oy - cy
        lx = c * px + s * py
        ly = -s * px + c * py
        dxl = c * rx + s * ry
        dyl = -s * rx + c * ry
        tn = -np.inf
        tf = np.inf
        axis = -1
        ok = True
        for a in range(3):
            if a == 0:
                o_, d_, lo, hi = lx, dxl, -hx, hx
            elif a == 1:
                o_, d_, lo, hi = ly, dyl, -hy, hy
            else:
                o_, d_, lo, hi = oz, rz, zb, zt
            if abs(d_) < 1e-12:
                if o_ < lo or o_ > hi:
                    ok = False
                    break
            else:
                ta = (lo - o_) / d_
                tb = (hi - o_) / d_
                if ta > tb:
                    ta, tb = tb, ta
                if ta > tn:
                    tn = ta
                    axis = a
                if tb < tf:
                    tf = tb
        if not ok or tn > tf or tn <= 0.0 or tn >= tbest:
            continue
        tbest = tn
        kind = BOX
        idx = int(boxes[b, 9])
        mat = int(boxes[b, 8])
        if axis == 2:
            nxo, nyo, nzo = 0.0, 0.0, (1.0 if rz < 0 else -1.0)
        else:
            lnx = (-1.0 if dxl > 0 else 1.0) if axis == 0 else 0.0
            lny = (-1.0 if dyl > 0 else 1.0) if axis == 1 else 0.0
            nxo, nyo, nzo = c * lnx - s * lny, s * lnx + c * lny, 0.0
    for k in range(cyls.shape[0]):
        cx, cy, r, zb, zt = cyls[k, 0], cyls[k, 1], cyls[k, 2], cyls[k, 3], cyls[k, 4]
        px = ox - cx
        py = oy - cy
        cc = px * px + py * py - r * r
        if cc < 0.0 and zb <= oz <= zt:
            continue  # optical centre inside the cylinder
        a = rx * rx + ry * ry
        if a > 1e-14 and cc >= 0.0:
            bq = 2.0 * (px * rx + py * ry)
            disc = bq * bq - 4.0 * a * cc
            if disc >= 0.0:
                tt = (-bq - np.sqrt(disc)) / (2.0 * a)
                if 0.0 < tt < tbest:
                    zz = oz + tt * rz
                    if zb <= zz <= zt:
                        tbest = tt
                        kind = CYLINDER
                        idx = int(cyls[k, 6])
                        mat = int(cyls[k, 5])
                        nxo, nyo, nzo = (px + tt * rx) / r, (py + tt * ry) / r, 0.0
        if rz < 0.0 and oz > zt:
            tt = (zt - oz) / rz
            if 0.0 < tt < tbest:
                qx = px + tt * rx
                qy = py + tt * ry
                if qx * qx + qy * qy <= r * r:
                    tbest = tt
                    kind = CYLINDER
                    idx = int(cyls[k, 6])
                    mat = int(cyls[k, 5])
                    nxo, nyo, nzo = 0.0, 0.0, 1.0
    for k in range(sphs.shape[0]):
        px = ox - sphs[k, 0]
        py = oy - sphs[k, 1]
        pz = oz - sphs[k, 2]
        r = sphs[k, 3]
        bq = px * rx + py * ry + pz * rz
        cc = px * px + py * py + pz * pz - r * r
        if cc < 0.0:
            continue  # optical centre inside the sphere
        disc = bq * bq - cc
        if disc < 0.0:
            continue
        tt = -bq - np.sqrt(disc)
        if 0.0 < tt < tbest:
            tbest = tt
            kind = SPHERE
            idx = int(sphs[k, 5])
            mat = int(sphs[k, 4])
            nxo, nyo, nzo = (px + tt * rx) / r, (py + tt * ry) / r, (pz + tt * rz) / r
    return tbest, kind, idx, mat, nxo, nyo, nzo


@nb.njit(cache=True)
def render_kernel(R, o, rays, pix, z, x0, y0, dx, dy, lip, zmax,
                  xmin, xmax, ymin, ymax, tile_lip, tile_max, tile, boxes, cyls, sphs,
                  all_boxes, all_cyls, all_sphs, sun, ambient, exposure, tex, haze_range, max_range,
                  shade, shadows, out_img, out_depth, out_kind):
    """Ray-cast one frame into ``out_img`` (radiance, DN), ``out_depth`` (m) and ``out_kind``.

    One ray per pixel centre: ``rays`` (H, W, 2) holds the normalised optical-frame
    direction (x/z, y/z) each pixel images (through the lens model), ``pix`` the pixel
    angle (rad, texture filtering); camera at ``o`` with rotation ``R`` (camera optical ->
    map); the terrain grid ``z`` with its bounds, Lipschitz bound and per-tile bounds as
    packed by :class:`uavnav.sim.render.Scene`; ``boxes`` / ``cyls`` / ``sphs`` the
    obstacles in front of the camera, ``all_*`` every obstacle (shadow rays); ``exposure``
    scales the radiance before the sensor saturates at 255 DN; ``tex`` the terrain texture.
    """
    ox, oy, oz = o[0], o[1], o[2]
    height, width = rays.shape[0], rays.shape[1]
    for v in range(height):
        for u in range(width):
            a0 = rays[v, u, 0]
            a1 = rays[v, u, 1]
            nrm = np.sqrt(a0 * a0 + a1 * a1 + 1.0)
            c0 = a0 / nrm
            c1 = a1 / nrm
            c2 = 1.0 / nrm
            rx = R[0, 0] * c0 + R[0, 1] * c1 + R[0, 2] * c2
            ry = R[1, 0] * c0 + R[1, 1] * c1 + R[1, 2] * c2
            rz = R[2, 0] * c0 + R[2, 1] * c1 + R[2, 2] * c2
            tob, kind, idx, mat, nxo, nyo, nzo = _obstacles(boxes, cyls, sphs, ox, oy, oz, rx, ry, rz,
                                                             max_range)
            tter = _march(z, x0, y0, dx, dy, lip, zmax, xmin, xmax, ymin, ymax, tile_lip, tile_max, tile,
                          ox, oy, oz, rx, ry, rz, tob)
            if tter < tob:
                t = tter
                kind = TERRAIN
                px = ox + t * rx
                py = oy + t * ry
                e = 0.5 * dx
                f = 0.5 * dy
                gx = (_terrain_h(z, x0, y0, dx, dy, px + e, py)
                      - _terrain_h(z, x0, y0, dx, dy, px - e, py)) / dx
                gy = (_terrain_h(z, x0, y0, dx, dy, px, py + f)
                      - _terrain_h(z, x0, y0, dx, dy, px, py - f)) / dy
                nn = np.sqrt(gx * gx + gy * gy + 1.0)
                nxo, nyo, nzo = -gx / nn, -gy / nn, 1.0 / nn
            else:
                t = tob
            out_kind[v, u] = kind
            if kind == SKY:
                out_depth[v, u] = np.inf
                if shade:
                    el = rz if rz > 0.0 else 0.0
                    sky = exposure * (205.0 - 70.0 * el)
                    out_img[v, u] = sky if sky < 255.0 else 255.0
                continue
            out_depth[v, u] = t * c2
            if shade:
                px = ox + t * rx
                py = oy + t * ry
                pz = oz + t * rz
                cosi = abs(nxo * rx + nyo * ry + nzo * rz)
                if cosi < 0.15:
                    cosi = 0.15
                footprint = t * pix / cosi
                alb = _albedo(kind, mat, idx, px, py, pz, nzo, footprint, tex)
                lam = nxo * sun[0] + nyo * sun[1] + nzo * sun[2]
                if lam < 0.0:
                    lam = 0.0
                if shadows and lam > 0.0:
                    # Shadow ray towards the sun from just above the surface; every obstacle
                    # counts (not only those in front of the camera), so shadows do not pop.
                    sx = px + 0.02 * nxo
                    sy = py + 0.02 * nyo
                    sz = pz + 0.02 * nzo
                    tsh = _obstacles(all_boxes, all_cyls, all_sphs, sx, sy, sz, sun[0], sun[1], sun[2],
                                     max_range)[0]
                    if tsh < max_range or _march(z, x0, y0, dx, dy, lip, zmax, xmin, xmax, ymin, ymax,
                                                 tile_lip, tile_max, tile, sx, sy, sz, sun[0], sun[1],
                                                 sun[2], max_range) < np.inf:
                        lam = 0.0
                val = 255.0 * alb * (ambient + (1.0 - ambient) * lam)
                hz = 1.0 - np.exp(-t / haze_range)
                val = exposure * (val * (1.0 - hz) + 190.0 * hz)
                out_img[v, u] = val if val < 255.0 else 255.0
