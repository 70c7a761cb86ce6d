"""A z-buffer rasteriser for the phantom's tube mesh, seen from inside.

The tube is a grid of vertices: rows along the centreline, columns around the wall
(periodic), each with attributes (arc length, normal, ...). Each quad is two triangles; a
quad that covers no pixel centre is skipped whole, a triangle facing away from the camera
is culled (from inside a closed tube the first surface a ray meets always faces it), one
that crosses the near plane is clipped against it, and the rest are filled row by row
with edge functions evaluated at pixel centres. Per pixel the nearest surface wins; its
z-depth, attributes and column are interpolated perspective-correctly.

Written by hand because what it has to produce (exact float z-depth and the tube
coordinates of every hit, deterministic to the byte, on one core) is a page here, while
the rasterisers on PyPI need a system OpenGL (moderngl, pyrender) or a deep-learning
stack (PyTorch3D) that the sample writer and CI machines do not have.
"""

from __future__ import annotations

import numpy as np
from numba import njit

NEAR_MM = 0.05  # the near clipping plane, camera z
SPAN_MARGIN_PX = 1e-6  # a row span is widened by this much against rounding; each pixel is still tested exactly
X, Y, IZ = 0, 1, 2  # a triangle's vertex table: pixel x, pixel y, 1/z, then s/z, col/z, n/z (3)
ATTRS = 8
PT, NRM, VERTEX = 8, 11, 14  # the projected-row table: then the camera-frame point, normal


@njit(cache=True, inline="always")
def _edge(ax, ay, bx, by):
    """Coefficients (A, B, C) of the edge function A x + B y + C of edge (a, b), positive
    on its left. They are computed in a fixed vertex order and negated for the other
    direction, so the two triangles sharing an edge get exactly opposite values at every
    pixel: no cracks between them."""
    if ax < bx or (ax == bx and ay < by):
        ea, eb = by - ay, ax - bx
        return -ea, -eb, ea * ax + eb * ay
    ea, eb = ay - by, bx - ax
    return ea, eb, -(ea * bx + eb * by)


@njit(cache=True, inline="always")
def _span(a, inv_a, value, lo, hi):
    """Narrow the pixel span [lo, hi] of a row to where a x + value is not negative (with a
    rounding margin: the exact test per pixel decides)."""
    if a > 0.0:
        return max(lo, np.ceil(-value * inv_a - SPAN_MARGIN_PX)), hi
    if a < 0.0:
        return lo, min(hi, np.floor(-value * inv_a + SPAN_MARGIN_PX))
    return (lo, hi) if value >= 0.0 else (lo, lo - 1.0)


@njit(cache=True, inline="always")
def _fill(x0, y0, i0, s0, c0, u0, p0, q0, x1, y1, i1, s1, c1, u1, p1, q1, x2, y2, i2, s2, c2, u2, p2, q2, zbuf, out):
    """Fill one projected triangle row by row over the span its edges leave. Per vertex:
    pixel x, y, 1/z, then s/z, col/z and the normal / z (u, p, q); ``out`` (5, H, W) gets
    s, col and the normal."""
    a0, b0, k0 = _edge(x1, y1, x2, y2)  # w0: the weight of vertex 0
    a1, b1, k1 = _edge(x2, y2, x0, y0)
    a2, b2, k2 = _edge(x0, y0, x1, y1)
    area = a2 * x2 + b2 * y2 + k2
    if area <= 0.0:
        return
    height, width = zbuf.shape
    x_min = max(np.ceil(min(x0, x1, x2)), 0.0)
    x_max = min(np.floor(max(x0, x1, x2)), width - 1.0)
    y_lo = max(int(np.ceil(min(y0, y1, y2))), 0)
    y_hi = min(int(np.floor(max(y0, y1, y2))), height - 1)
    if x_min > x_max:
        return
    inv0 = 1.0 / a0 if a0 != 0.0 else 0.0
    inv1 = 1.0 / a1 if a1 != 0.0 else 0.0
    inv2 = 1.0 / a2 if a2 != 0.0 else 0.0
    for py in range(y_lo, y_hi + 1):
        fy = float(py)
        r0, r1, r2 = b0 * fy + k0, b1 * fy + k1, b2 * fy + k2
        lo, hi = _span(a0, inv0, r0, x_min, x_max)
        lo, hi = _span(a1, inv1, r1, lo, hi)
        lo, hi = _span(a2, inv2, r2, lo, hi)
        for px in range(int(lo), int(hi) + 1):
            fx = float(px)
            w0, w1, w2 = a0 * fx + r0, a1 * fx + r1, a2 * fx + r2
            if w0 < 0.0 or w1 < 0.0 or w2 < 0.0:
                continue
            scale = 1.0 / (w0 * i0 + w1 * i1 + w2 * i2)
            z = area * scale
            if z < zbuf[py, px]:
                zbuf[py, px] = z
                out[0, py, px] = (w0 * s0 + w1 * s1 + w2 * s2) * scale
                out[1, py, px] = (w0 * c0 + w1 * c1 + w2 * c2) * scale
                out[2, py, px] = (w0 * u0 + w1 * u1 + w2 * u2) * scale
                out[3, py, px] = (w0 * p0 + w1 * p1 + w2 * p2) * scale
                out[4, py, px] = (w0 * q0 + w1 * q1 + w2 * q2) * scale


@njit(cache=True, inline="always")
def _fill_table(v, zbuf, out):
    """_fill for a (3, ATTRS) vertex table."""
    _fill(
        v[0, 0], v[0, 1], v[0, 2], v[0, 3], v[0, 4], v[0, 5], v[0, 6], v[0, 7],
        v[1, 0], v[1, 1], v[1, 2], v[1, 3], v[1, 4], v[1, 5], v[1, 6], v[1, 7],
        v[2, 0], v[2, 1], v[2, 2], v[2, 3], v[2, 4], v[2, 5], v[2, 6], v[2, 7],
        zbuf, out,
    )  # fmt: skip


@njit(cache=True)
def _fill_clipped(p, fx, fy, cx, cy, zbuf, out):
    """Clip a camera-frame triangle (3 vertices x [x, y, z, s, col, n (3)]) against the
    near plane and fill what is left (a triangle or a quad, as a fan)."""
    q = np.empty((4, ATTRS))
    n = 0
    for a in range(3):
        b = (a + 1) % 3
        za, zb = p[a, 2], p[b, 2]
        if za >= NEAR_MM:
            q[n] = p[a]
            n += 1
        if (za >= NEAR_MM) != (zb >= NEAR_MM):
            lo, hi = (a, b) if za >= NEAR_MM else (b, a)  # interpolate from the vertex in front
            t = (NEAR_MM - p[lo, 2]) / (p[hi, 2] - p[lo, 2])
            q[n] = p[lo] + t * (p[hi] - p[lo])
            q[n, 2] = NEAR_MM
            n += 1
    v = np.empty((3, ATTRS))
    for k in range(1, n - 1):
        for m, src in enumerate((0, k, k + 1)):
            inv = 1.0 / q[src, 2]
            v[m, X] = fx * q[src, 0] * inv + cx
            v[m, Y] = fy * q[src, 1] * inv + cy
            v[m, IZ] = inv
            v[m, 3:] = q[src, 3:] * inv
        _fill_table(v, zbuf, out)


SMALL_QUAD_PX = 12  # a quad whose pixel bounding box holds at most this many centres is filled pixel by pixel


@njit(cache=True, inline="always")
def _shade_pixel(py, px, w0, w1, w2, area, a, b, c, zbuf, out):
    """Depth-test one pixel inside triangle (a, b, c) (vertex tuples: x, y, 1/z, s/z, col/z,
    n/z) with edge weights w and keep its interpolated attributes if it is the nearest."""
    scale = 1.0 / (w0 * a[2] + w1 * b[2] + w2 * c[2])
    z = area * scale
    if z < zbuf[py, px]:
        zbuf[py, px] = z
        out[0, py, px] = (w0 * a[3] + w1 * b[3] + w2 * c[3]) * scale
        out[1, py, px] = (w0 * a[4] + w1 * b[4] + w2 * c[4]) * scale
        out[2, py, px] = (w0 * a[5] + w1 * b[5] + w2 * c[5]) * scale
        out[3, py, px] = (w0 * a[6] + w1 * b[6] + w2 * c[6]) * scale
        out[4, py, px] = (w0 * a[7] + w1 * b[7] + w2 * c[7]) * scale


@njit(cache=True, inline="always")
def _fill_small_quad(a, b, c, d, x_lo, x_hi, y_lo, y_hi, zbuf, out):
    """Fill the triangles (a, b, c) and (a, c, d) of a quad a few pixels across by testing
    every pixel centre of its bounding box against both: one setup for the pair instead of
    a span walk each. Same edge functions, same tests, same arithmetic as ``_fill`` (and the
    first triangle before the second at every pixel), so the same bytes come out."""
    a0, b0, k0 = _edge(b[0], b[1], c[0], c[1])  # triangle 1: weights of a, b, c
    a1, b1, k1 = _edge(c[0], c[1], a[0], a[1])
    a2, b2, k2 = _edge(a[0], a[1], b[0], b[1])
    area1 = a2 * c[0] + b2 * c[1] + k2
    e0, f0, g0 = _edge(c[0], c[1], d[0], d[1])  # triangle 2: weights of a, c, d
    e1, f1, g1 = _edge(d[0], d[1], a[0], a[1])
    e2, f2, g2 = _edge(a[0], a[1], c[0], c[1])
    area2 = e2 * d[0] + f2 * d[1] + g2
    if area1 <= 0.0 and area2 <= 0.0:
        return
    # each triangle's own pixel box (a centre on the quad's box but off a triangle's is not its)
    t1x0, t1x1 = np.ceil(min(a[0], b[0], c[0])), np.floor(max(a[0], b[0], c[0]))
    t1y0, t1y1 = np.ceil(min(a[1], b[1], c[1])), np.floor(max(a[1], b[1], c[1]))
    t2x0, t2x1 = np.ceil(min(a[0], c[0], d[0])), np.floor(max(a[0], c[0], d[0]))
    t2y0, t2y1 = np.ceil(min(a[1], c[1], d[1])), np.floor(max(a[1], c[1], d[1]))
    for py in range(y_lo, y_hi + 1):
        fy = float(py)
        r0, r1, r2 = b0 * fy + k0, b1 * fy + k1, b2 * fy + k2
        q0, q1, q2 = f0 * fy + g0, f1 * fy + g1, f2 * fy + g2
        for px in range(x_lo, x_hi + 1):
            fx = float(px)
            if area1 > 0.0:
                w0, w1, w2 = a0 * fx + r0, a1 * fx + r1, a2 * fx + r2
                if w0 >= 0.0 and w1 >= 0.0 and w2 >= 0.0 and t1x0 <= fx <= t1x1 and t1y0 <= fy <= t1y1:
                    _shade_pixel(py, px, w0, w1, w2, area1, a, b, c, zbuf, out)
            if area2 > 0.0:
                w0, w1, w2 = e0 * fx + q0, e1 * fx + q1, e2 * fx + q2
                if w0 >= 0.0 and w1 >= 0.0 and w2 >= 0.0 and t2x0 <= fx <= t2x1 and t2y0 <= fy <= t2y1:
                    _shade_pixel(py, px, w0, w1, w2, area2, a, c, d, zbuf, out)


@njit(cache=True, inline="always")
def _project_row(vertices, vertex_normals, row, s, origin, rotation, fx, fy, cx, cy, ring):
    """One table row's vertices in the camera frame, projected: ``ring`` (n_cols, VERTEX)
    gets x, y, 1/z (0 behind the near plane), s/z, col/z, n/z (3), then the camera-frame
    point and normal (for clipping)."""
    for j in range(vertices.shape[1]):
        d0 = vertices[row, j, 0] - origin[0]
        d1 = vertices[row, j, 1] - origin[1]
        d2 = vertices[row, j, 2] - origin[2]
        n0, n1, n2 = vertex_normals[row, j, 0], vertex_normals[row, j, 1], vertex_normals[row, j, 2]
        for a in range(3):
            ring[j, PT + a] = d0 * rotation[0, a] + d1 * rotation[1, a] + d2 * rotation[2, a]
            ring[j, NRM + a] = n0 * rotation[0, a] + n1 * rotation[1, a] + n2 * rotation[2, a]
        z = ring[j, PT + 2]
        iz = 1.0 / z if z >= NEAR_MM else 0.0
        ring[j, X] = fx * ring[j, PT] * iz + cx
        ring[j, Y] = fy * ring[j, PT + 1] * iz + cy
        ring[j, IZ] = iz
        ring[j, 3] = s * iz
        ring[j, 4] = j * iz
        for a in range(3):
            ring[j, 5 + a] = ring[j, NRM + a] * iz


@njit(cache=True)
def rasterise_tube(vertices, vertex_normals, rows, row_s, origin, rotation, fx, fy, cx, cy, zbuf, out):
    """Rasterise the tube grid ``vertices[rows]`` (world mm; columns periodic) seen from a
    camera at ``origin`` with axes ``rotation`` (columns: x, y, z in world coordinates),
    with each row's arc length ``row_s`` and the vertex normals (world), into ``zbuf``
    (H, W: z-depth, inf where nothing is hit) and ``out`` (5, H, W: arc length, column
    0..C unwrapped across the seam, normal in the camera frame). Triangles per quad (i, j):
    (i, j) (i, j+1) (i+1, j+1) and (i, j) (i+1, j+1) (i+1, j). Rows are projected as the
    strip reaches them, two at a time (a working set that stays in cache)."""
    n_rows, n_cols = rows.shape[0], vertices.shape[1]
    height, width = zbuf.shape
    ring = np.empty((2, n_cols, VERTEX))
    if n_rows:
        _project_row(vertices, vertex_normals, rows[0], row_s[0], origin, rotation, fx, fy, cx, cy, ring[0])
    clip = np.empty((3, ATTRS))
    for i in range(n_rows - 1):
        near, far = ring[i % 2], ring[(i + 1) % 2]
        _project_row(vertices, vertex_normals, rows[i + 1], row_s[i + 1], origin, rotation, fx, fy, cx, cy, far)
        for j in range(n_cols):
            k = j + 1 if j + 1 < n_cols else 0
            ta, tb, tc, td = near[j], near[k], far[k], far[j]
            fa, fb, fc, fd = ta[IZ] > 0.0, tb[IZ] > 0.0, tc[IZ] > 0.0, td[IZ] > 0.0
            if not (fa or fb or fc or fd):
                continue
            seam = n_cols if k == 0 else 0.0  # the column value of j + 1 across the seam
            if fa and fb and fc and fd:
                xa, xb, xc, xd = ta[X], tb[X], tc[X], td[X]
                ya, yb, yc, yd = ta[Y], tb[Y], tc[Y], td[Y]
                x_lo, x_hi = np.ceil(min(xa, xb, xc, xd)), min(np.floor(max(xa, xb, xc, xd)), width - 1.0)
                if x_lo > x_hi:
                    continue  # covers no pixel column (off screen, or thinner than a pixel)
                y_lo, y_hi = np.ceil(min(ya, yb, yc, yd)), min(np.floor(max(ya, yb, yc, yd)), height - 1.0)
                if y_lo > y_hi:
                    continue
                a = (xa, ya, ta[2], ta[3], ta[4], ta[5], ta[6], ta[7])
                b = (xb, yb, tb[2], tb[3], tb[4] + seam * tb[2], tb[5], tb[6], tb[7])
                c = (xc, yc, tc[2], tc[3], tc[4] + seam * tc[2], tc[5], tc[6], tc[7])
                d = (xd, yd, td[2], td[3], td[4], td[5], td[6], td[7])
                x_lo, y_lo = max(x_lo, 0.0), max(y_lo, 0.0)
                if (x_hi - x_lo + 1.0) * (y_hi - y_lo + 1.0) <= SMALL_QUAD_PX:
                    _fill_small_quad(a, b, c, d, int(x_lo), int(x_hi), int(y_lo), int(y_hi), zbuf, out)
                    continue
                _fill(
                    a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7],
                    b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7],
                    c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7],
                    zbuf, out,
                )  # fmt: skip
                _fill(
                    a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7],
                    c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7],
                    d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7],
                    zbuf, out,
                )  # fmt: skip
                continue
            for tri in range(2):  # near the camera: clip in the camera frame, then project
                for m in range(3):
                    # corners (row 0 = i, 1 = i + 1; column 0 = j, 1 = k): (0,0) (0,1) (1,1), (0,0) (1,1) (1,0)
                    r = 0 if m == 0 or (m == 1 and tri == 0) else 1
                    q = 0 if m == 0 or (m == 2 and tri == 1) else 1
                    t = (near if r == 0 else far)[j if q == 0 else k]
                    for a in range(3):
                        clip[m, a] = t[PT + a]
                        clip[m, 5 + a] = t[NRM + a]
                    clip[m, 3] = row_s[i + r]
                    clip[m, 4] = j + float(q)
                _fill_clipped(clip, fx, fy, cx, cy, zbuf, out)
