"""Taichi kernels of the off-screen renderer: a sphere splatter with an integer z-buffer.

Why a splatter: GGUI needs Vulkan and a window system; a run on a headless CPU
or GPU node still has to write frames. These kernels are plain Taichi loops,
so the same code runs on every arch, and they read the simulation's fields in
place (passed as ``ti.template()``), so a frame costs no host copy of the bed,
only of the finished image.

All image fields are indexed [row, col], row 0 at the top, as numpy images
are, so the finished frame leaves by one contiguous copy.

One frame, in :meth:`Splatter.draw` (top-level loops run one after another):

1. clear + extra spheres (the intruder, markers; few, possibly large), in
   parallel over pixels: key = KEY_EMPTY; inside the screen rectangle that
   bounds the extra spheres (computed on the host, :func:`sphere_rect`) cast
   the pixel's ray and keep the nearest hit of each sphere k, id = SPHERE_ID0 + k.
2. beads, in parallel over beads a < n: skip a bead whose radius is <= 0 or,
   with a cutaway plane (p, m), whose centre lies in front of it,
   (x_a - p).m > 0. Otherwise bound its image on the screen (below), cast the
   ray through every pixel centre in the bound (in camera coordinates, see
   "Rays") and, where it hits the sphere at distance t > 0, ``ti.atomic_min``
   the 64-bit key

       key = (bits(float32(t)) << 32) | id,        id = a

   bits() is the IEEE bit pattern, which orders like the value for t > 0.
   Integer atomics make the winner independent of the thread schedule: the
   nearest hit wins, an exact depth tie goes to the lower id. (A plain read
   first skips the atomic when the pixel already holds a nearer key.)
3. shade, in parallel over pixels: decode id, intersect its sphere again to get
   the hit point X and normal N = (X - c)/R, and write
       rgb = base (k_a + k_d max(0, N.L)) + k_s max(0, N.H)^32   (k_s only where N.L > 0)
   L the unit direction toward the light (from the camera side, above-left),
   H = (L - d)/|L - d| with d the ray direction. base is the bead's colour
   from the colormap (value[a], see :mod:`.colormap`), a uniform bead colour,
   or the extra sphere's colour; pixels that hit nothing get the background;
   out = uint8(255 rgb + 1/2).
4. segments (the box outline), serially: each segment is sampled twice per
   pixel of its projected length; a sample is drawn where it is nearer than the
   z-buffer (or where the z-buffer is empty).

Rays (see :mod:`.camera` for the frame e, r, u, f). The centre of pixel
(row, col) has NDC x_n = 2 (col + 1/2)/W - 1, y_n = 1 - 2 (row + 1/2)/H and

    perspective:   origin e,                       d = unit(f + x_n sx r + y_n sy u)
    orthographic:  origin e + x_n sx r + y_n sy u, d = f

with sx = tan(fov/2) W/H, sy = tan(fov/2) (perspective) or sx = h W/H, sy = h
(orthographic). Ray-sphere hit (centre c, radius R, origin o, unit d):
b = (o - c).d, q = o - c - b d, t = -b - sqrt(R^2 - q.q) if R^2 >= q.q.
(The perpendicular form q.q keeps the discriminant accurate in float32.)
The bead pass does the same test in camera coordinates, C = (cx, cy, cz):
perspective, D = (X, Y, 1) with X = x_n sx, Y = y_n sy, a hit where
|C x D|^2 <= R^2 |D|^2 (no square root for a miss) at
t = C.D/|D| - sqrt(R^2 - |C x D|^2/|D|^2); orthographic, a hit where
rho^2 = (cx - X)^2 + (cy - Y)^2 <= R^2 at t = cz - sqrt(R^2 - rho^2).
Both t are the depth the extra spheres use (distance from the eye, or along f).

Screen bound of a sphere with camera coordinates (cx, cy, cz): orthographic,
the disk x_n = cx/sx +- R/sx (same for y). Perspective, the exact extent of the
projected ellipse: the tangent lines through the eye in the (x, z) plane have
slopes s = x/z solving s^2 (cz^2 - R^2) - 2 s cx cz + cx^2 - R^2 = 0, i.e.

    s = (cx cz +- R sqrt(cx^2 + cz^2 - R^2)) / (cz^2 - R^2),   x_n = s / sx,

likewise in (y, z). A bead that reaches behind the eye plane (cz <= R) is
skipped; an extra sphere that does is tested over the whole screen.
"""

import math

import numpy as np
import taichi as ti

from .colormap import MAX_CONTROL_POINTS

#: key of a pixel that nothing covers (largest int64)
KEY_EMPTY = (1 << 63) - 1
#: id of the first extra sphere in a key's low 32 bits (beads use 0 .. n-1)
SPHERE_ID0 = (1 << 31) - 1024

vec3 = ti.types.vector(3, ti.f32)  # rendering needs no f64: f32 whatever the run's precision


@ti.func
def _hit(o, d, c, R):
    """Distance t along the unit ray (o, d) to the first hit of sphere (c, R);
    -1 when the ray misses."""
    oc = o - c
    b = oc.dot(d)
    q = oc - b * d
    disc = R * R - q.dot(q)
    t = -1.0
    if disc >= 0.0:
        t = -b - ti.sqrt(disc)
    return t


@ti.func
def _depth_bits(t):
    """The upper 32 bits of a z-buffer key: float32 bit pattern of t > 0."""
    return ti.cast(ti.bit_cast(ti.cast(t, ti.f32), ti.i32), ti.i64)


@ti.data_oriented
class Splatter:
    """Owns the image-sized fields and runs the kernels; see the module docstring.

    Fields (allocated once here): key (H, W) int64 z-buffer; out (H, W) uint8x3
    image; cmap (MAX_CONTROL_POINTS)
    colormap table; sph_c, sph_r, sph_rgb (max_spheres) extra spheres; seg
    (max_segments, 2) segment end points and seg_rgb their colours; vrange (2)
    the value range found by :meth:`value_range`.
    """

    def __init__(self, width: int, height: int, max_spheres: int = 8, max_segments: int = 64):
        if width < 1 or height < 1:
            raise ValueError(f"image size {width} x {height} must be positive")
        self.width, self.height = int(width), int(height)
        self.max_spheres, self.max_segments = int(max_spheres), int(max_segments)
        W, H = self.width, self.height
        self.key = ti.field(ti.i64, shape=(H, W))
        self.out = ti.Vector.field(3, ti.u8, shape=(H, W))
        self.cmap = ti.Vector.field(3, ti.f32, shape=MAX_CONTROL_POINTS)
        self.sph_c = ti.Vector.field(3, float, shape=self.max_spheres)
        self.sph_r = ti.field(float, shape=self.max_spheres)
        self.sph_rgb = ti.Vector.field(3, ti.f32, shape=self.max_spheres)
        self.seg = ti.Vector.field(3, float, shape=(self.max_segments, 2))
        self.seg_rgb = ti.Vector.field(3, ti.f32, shape=self.max_segments)
        self.vrange = ti.field(float, shape=2)

    # ------------------------------------------------------------------ helpers
    @ti.func
    def _ray(self, row, col, eye, r, u, f, sx, sy, ortho):
        """Origin and unit direction of the ray through the centre of pixel (row, col)."""
        xn = 2.0 * (col + 0.5) / self.width - 1.0
        yn = 1.0 - 2.0 * (row + 0.5) / self.height
        o = eye
        d = f
        if ortho != 0:
            o = ti.cast(eye + (xn * sx) * r + (yn * sy) * u, ti.f32)
        else:
            d = ti.cast((f + (xn * sx) * r + (yn * sy) * u).normalized(), ti.f32)
        return o, d

    @ti.func
    def _colour(self, v, vmin, inv_span, ncp):
        """Colormap lookup (see .colormap): value v -> float32 rgb."""
        s = (v - vmin) * inv_span
        if not (s == s):  # NaN
            s = 0.0
        s = ti.min(ti.max(s, 0.0), 1.0)
        q = s * (ncp - 1)
        k = ti.min(ti.cast(ti.floor(q), ti.i32), ncp - 2)
        w = ti.cast(q - k, ti.f32)
        return self.cmap[k] + w * (self.cmap[k + 1] - self.cmap[k])

    # ------------------------------------------------------------------ kernels
    @ti.kernel
    def value_range(self, value: ti.template(), n: ti.i32):
        """Reads value[0:n]; writes vrange = (min, max) of its finite entries
        (min/max atomics are exact, so the result is deterministic)."""
        self.vrange[0] = ti.math.inf
        self.vrange[1] = -ti.math.inf
        for a in range(n):
            v = value[a]
            if v == v and ti.abs(v) < ti.math.inf:
                ti.atomic_min(self.vrange[0], v)
                ti.atomic_max(self.vrange[1], v)

    @ti.kernel
    def draw(self, x: ti.template(), radius: ti.template(), value: ti.template(), n: ti.i32,
             eye: vec3, r: vec3, u: vec3, f: vec3, sx: float, sy: float, ortho: ti.i32,
             cut_on: ti.i32, cut_p: vec3, cut_m: vec3,
             use_value: ti.i32, vmin: float, inv_span: float, ncp: ti.i32, bead_rgb: vec3,
             n_sph: ti.i32, rect: ti.types.vector(4, ti.i32), n_seg: ti.i32, line_px: ti.i32,
             light: vec3, k_a: float, k_d: float, k_s: float, bg: vec3):
        """One frame.

        Reads x[0:n] (centres, m), radius[0:n] (m), value[0:n] (colour scalar,
        read only when use_value != 0), cmap[0:ncp], sph_c/sph_r/sph_rgb[0:n_sph]
        (tested inside rect = (row0, row1, col0, col1), ends excluded),
        seg/seg_rgb[0:n_seg]; writes key and out (the finished image).
        Camera: eye, r, u, f, sx, sy, ortho as in the module docstring.
        Cutaway (cut_on != 0): beads with (x - cut_p).cut_m > 0 are not drawn.
        Shading: light (unit, toward the light), k_a, k_d, k_s; bg background.
        """
        W, H = self.width, self.height
        # 1. clear, and the extra spheres inside their rectangle
        for row, col in self.key:
            best = ti.i64(KEY_EMPTY)
            if rect[0] <= row < rect[1] and rect[2] <= col < rect[3]:
                o, dr = self._ray(row, col, eye, r, u, f, sx, sy, ortho)
                for k in range(n_sph):
                    t = _hit(o, dr, self.sph_c[k], self.sph_r[k])
                    if t > 0.0:
                        best = ti.min(best, (_depth_bits(t) << 32) | ti.cast(SPHERE_ID0 + k, ti.i64))
            self.key[row, col] = best
        # 2. beads, splatted over their screen bound
        for a in range(n):
            c = x[a]
            R = radius[a]
            keep = R > 0.0
            if cut_on != 0:
                if (c - cut_p).dot(cut_m) > 0.0:
                    keep = False
            d = c - eye
            cx, cy, cz = d.dot(r), d.dot(u), d.dot(f)
            xlo, xhi, ylo, yhi = 0.0, 0.0, 0.0, 0.0
            if ortho != 0:
                xlo, xhi = (cx - R) / sx, (cx + R) / sx
                ylo, yhi = (cy - R) / sy, (cy + R) / sy
            elif cz > R:
                den = cz * cz - R * R
                qx = R * ti.sqrt(cx * cx + den)
                qy = R * ti.sqrt(cy * cy + den)
                xlo, xhi = (cx * cz - qx) / (den * sx), (cx * cz + qx) / (den * sx)
                ylo, yhi = (cy * cz - qy) / (den * sy), (cy * cz + qy) / (den * sy)
            else:
                keep = False
            if keep:
                # pixel centres inside the bound: col + 1/2 in [(xlo+1) W/2, (xhi+1) W/2],
                # row + 1/2 in [(1-yhi) H/2, (1-ylo) H/2]
                c0 = ti.max(ti.cast(ti.floor((xlo + 1.0) * 0.5 * W - 0.5), ti.i32), 0)
                c1 = ti.min(ti.cast(ti.ceil((xhi + 1.0) * 0.5 * W - 0.5), ti.i32), W - 1)
                r0 = ti.max(ti.cast(ti.floor((1.0 - yhi) * 0.5 * H - 0.5), ti.i32), 0)
                r1 = ti.min(ti.cast(ti.ceil((1.0 - ylo) * 0.5 * H - 0.5), ti.i32), H - 1)
                R2 = R * R
                for row in range(r0, r1 + 1):
                    Y = (1.0 - 2.0 * (row + 0.5) / H) * sy
                    for col in range(c0, c1 + 1):
                        X = (2.0 * (col + 0.5) / W - 1.0) * sx
                        t = -1.0
                        if ortho != 0:
                            rho2 = (cx - X) ** 2 + (cy - Y) ** 2
                            if rho2 <= R2:
                                t = cz - ti.sqrt(R2 - rho2)
                        else:
                            # ray direction D = (X, Y, 1) in camera coordinates; the squared
                            # distance of the centre from the ray is |C x D|^2 / |D|^2
                            D2 = X * X + Y * Y + 1.0
                            px = cy - cz * Y
                            py = cz * X - cx
                            pz = cx * Y - cy * X
                            p2 = px * px + py * py + pz * pz
                            if p2 <= R2 * D2:
                                inv = 1.0 / ti.sqrt(D2)
                                t = (cx * X + cy * Y + cz) * inv - ti.sqrt(R2 - p2 * inv * inv)
                        if t > 0.0:
                            kk = (_depth_bits(t) << 32) | ti.cast(a, ti.i64)
                            if kk < self.key[row, col]:
                                ti.atomic_min(self.key[row, col], kk)
        # 3. shade (in the default float type), straight to uint8
        for row, col in self.key:
            kk = self.key[row, col]
            rgb = bg
            if kk != ti.i64(KEY_EMPTY):
                sid = ti.cast(kk - ((kk >> 32) << 32), ti.i32)
                c = vec3(0.0)
                R = 0.0
                base = bead_rgb
                if sid >= SPHERE_ID0:
                    c = ti.cast(self.sph_c[sid - SPHERE_ID0], ti.f32)
                    R = self.sph_r[sid - SPHERE_ID0]
                    base = self.sph_rgb[sid - SPHERE_ID0]
                else:
                    c = ti.cast(x[sid], ti.f32)
                    R = radius[sid]
                    if use_value != 0:
                        base = ti.cast(self._colour(value[sid], vmin, inv_span, ncp), ti.f32)
                o, dr = self._ray(row, col, eye, r, u, f, sx, sy, ortho)
                t = ti.max(_hit(o, dr, c, R), 0.0)
                nrm = ((o + t * dr - c) / R).normalized()
                hv = (light - dr).normalized()
                lam = ti.max(nrm.dot(light), 0.0)
                rgb = ti.cast(base * (k_a + k_d * lam), ti.f32)
                if lam > 0.0:
                    h = ti.max(nrm.dot(hv), 0.0)
                    h = h * h
                    h = h * h
                    h = h * h
                    h = h * h
                    rgb += ti.cast(k_s * (h * h), ti.f32)  # (N.H)^32 by five squarings
            self.out[row, col] = ti.cast(ti.min(ti.max(rgb * 255.0 + 0.5, 0.0), 255.0), ti.u8)
        # 4. segments, serial (deterministic where segments cross)
        ti.loop_config(serialize=True)
        for s in range(n_seg):
            p0 = self.seg[s, 0]
            p1 = self.seg[s, 1]
            segc = ti.cast(ti.min(ti.max(self.seg_rgb[s] * 255.0 + 0.5, 0.0), 255.0), ti.u8)
            # projected length in pixels sets the number of samples
            a0 = self._ndc(p0, eye, r, u, f, sx, sy, ortho)
            a1 = self._ndc(p1, eye, r, u, f, sx, sy, ortho)
            lpx = ti.max(ti.abs(a1[0] - a0[0]) * 0.5 * W, ti.abs(a1[1] - a0[1]) * 0.5 * H)
            m = ti.min(ti.cast(lpx, ti.i32) * 2 + 2, 8 * (W + H))
            for k in range(m + 1):
                p = p0 + (p1 - p0) * (k / m)
                a2 = self._ndc(p, eye, r, u, f, sx, sy, ortho)
                col = ti.cast(ti.floor((a2[0] + 1.0) * 0.5 * W), ti.i32)
                row = ti.cast(ti.floor((1.0 - a2[1]) * 0.5 * H), ti.i32)
                tp = a2[2]
                for di, dj in ti.ndrange(line_px, line_px):
                    rr, cc = row + di - line_px // 2, col + dj - line_px // 2
                    if 0 <= rr < H and 0 <= cc < W and tp > 0.0:
                        kz = self.key[rr, cc]
                        draw_it = kz == ti.i64(KEY_EMPTY)
                        if not draw_it:
                            zb = ti.bit_cast(ti.cast(kz >> 32, ti.i32), ti.f32)
                            draw_it = ti.cast(tp, ti.f32) <= zb * 1.0005
                        if draw_it:
                            self.out[rr, cc] = segc

    @ti.func
    def _ndc(self, p, eye, r, u, f, sx, sy, ortho):
        """World point -> (x_n, y_n, depth); depth is the distance from the eye
        (perspective) or along f (orthographic), the metric of the z-buffer."""
        d = p - eye
        cx, cy, cz = d.dot(r), d.dot(u), d.dot(f)
        res = vec3(0.0)
        if ortho != 0:
            res = vec3(cx / sx, cy / sy, cz)
        else:
            zz = ti.max(cz, 1e-12)
            res = vec3(cx / (zz * sx), cy / (zz * sy), d.norm())
        return res


def sphere_rect(spheres, eye, r, u, f, sx, sy, ortho, width, height):
    """Pixel rectangle (row0, row1, col0, col1), ends excluded, that holds the
    images of the extra spheres [(centre, radius), ...] (the bound of the module
    docstring, plus one pixel); the whole screen when one reaches behind a
    perspective eye; empty (0, 0, 0, 0) when there are none."""
    if not spheres:
        return (0, 0, 0, 0)
    rows0, rows1, cols0, cols1 = [], [], [], []
    for c, R in spheres:
        d = np.asarray(c, dtype=np.float64) - np.asarray(eye, dtype=np.float64)
        cx, cy, cz = d @ r, d @ u, d @ f
        if ortho:
            xlo, xhi, ylo, yhi = (cx - R) / sx, (cx + R) / sx, (cy - R) / sy, (cy + R) / sy
        elif cz > R * (1.0 + 1e-9):
            den = cz * cz - R * R
            qx, qy = R * math.sqrt(cx * cx + den), R * math.sqrt(cy * cy + den)
            xlo, xhi = (cx * cz - qx) / (den * sx), (cx * cz + qx) / (den * sx)
            ylo, yhi = (cy * cz - qy) / (den * sy), (cy * cz + qy) / (den * sy)
        else:
            return (0, height, 0, width)
        cols0.append(math.floor((xlo + 1.0) * 0.5 * width) - 1)
        cols1.append(math.ceil((xhi + 1.0) * 0.5 * width) + 1)
        rows0.append(math.floor((1.0 - yhi) * 0.5 * height) - 1)
        rows1.append(math.ceil((1.0 - ylo) * 0.5 * height) + 1)
    clip = lambda v, hi: int(min(max(v, 0), hi))  # noqa: E731
    return (clip(min(rows0), height), clip(max(rows1), height),
            clip(min(cols0), width), clip(max(cols1), width))
