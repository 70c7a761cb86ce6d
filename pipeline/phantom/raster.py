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


@njit(cache=True)
def rasterise_tube(vertices, vertex_normals, rows, row_s, origin, rotation, fx, fy, cx, cy, zbuf, out):
    """Rasterise the tube grid ``vertices[rows]`` (world mm; columns periodic) seen from a
    camera at ``origin`` with axes ``rotation`` (columns: x, y, z in world coordinates),
    with each row's arc length ``row_s`` and the vertex normals (world), into ``zbuf``
    (H, W: z-depth, inf where nothing is hit) and ``out`` (5, H, W: arc length, column
    0..C unwrapped across the seam, normal in the camera frame). Triangles per quad (i, j):
    (i, j) (i, j+1) (i+1, j+1) and (i, j) (i+1, j+1) (i+1, j)."""
    n_rows, n_cols = rows.shape[0], vertices.shape[1]
    height, width = zbuf.shape
    points = np.empty((n_rows, n_cols, 3))
    normals = np.empty((n_rows, n_cols, 3))
    px = np.empty((n_rows, n_cols))
    py = np.empty((n_rows, n_cols))
    iz = np.empty((n_rows, n_cols))
    front = np.empty((n_rows, n_cols), np.bool_)
    for i in range(n_rows):
        row = rows[i]
        for j in range(n_cols):
            d0 = vertices[row, j, 0] - origin[0]
            d1 = vertices[row, j, 1] - origin[1]
            d2 = vertices[row, j, 2] - origin[2]
            n0, n1, n2 = vertex_normals[row, j, 0], vertex_normals[row, j, 1], vertex_normals[row, j, 2]
            for a in range(3):
                points[i, j, a] = d0 * rotation[0, a] + d1 * rotation[1, a] + d2 * rotation[2, a]
                normals[i, j, a] = n0 * rotation[0, a] + n1 * rotation[1, a] + n2 * rotation[2, a]
            z = points[i, j, 2]
            front[i, j] = z >= NEAR_MM
            iz[i, j] = 1.0 / z if front[i, j] else 0.0
            px[i, j] = fx * points[i, j, 0] * iz[i, j] + cx
            py[i, j] = fy * points[i, j, 1] * iz[i, j] + cy
    pre = np.empty((n_rows, n_cols, 5))  # s/z, col/z, n/z per vertex
    for i in range(n_rows):
        for j in range(n_cols):
            pre[i, j, 0] = row_s[i] * iz[i, j]
            pre[i, j, 1] = j * iz[i, j]
            for a in range(3):
                pre[i, j, 2 + a] = normals[i, j, a] * iz[i, j]
    clip = np.empty((3, ATTRS))
    corners = np.empty((2, 3, 2), np.int64)
    for i in range(n_rows - 1):
        for j in range(n_cols):
            k = j + 1 if j + 1 < n_cols else 0
            fa, fb, fc, fd = front[i, j], front[i, k], front[i + 1, k], front[i + 1, j]
            if not (fa or fb or fc or fd):
                continue
            if fa and fb and fc and fd:
                xa, xb, xc, xd = px[i, j], px[i, k], px[i + 1, k], px[i + 1, j]
                ya, yb, yc, yd = py[i, j], py[i, k], py[i + 1, k], py[i + 1, j]
                if np.ceil(min(xa, xb, xc, xd)) > min(np.floor(max(xa, xb, xc, xd)), width - 1.0):
                    continue  # covers no pixel column (off screen, or thinner than a pixel)
                if np.ceil(min(ya, yb, yc, yd)) > min(np.floor(max(ya, yb, yc, yd)), height - 1.0):
                    continue
                ia, ib, ic, id_ = iz[i, j], iz[i, k], iz[i + 1, k], iz[i + 1, j]
                seam = n_cols if k == 0 else 0  # the column value of j + 1 across the seam
                pa, pb, pc, pd = pre[i, j], pre[i, k], pre[i + 1, k], pre[i + 1, j]
                cb, cc = pb[1] + seam * ib, pc[1] + seam * ic
                _fill(
                    xa, ya, ia, pa[0], pa[1], pa[2], pa[3], pa[4],
                    xb, yb, ib, pb[0], cb, pb[2], pb[3], pb[4],
                    xc, yc, ic, pc[0], cc, pc[2], pc[3], pc[4],
                    zbuf, out,
                )  # fmt: skip
                _fill(
                    xa, ya, ia, pa[0], pa[1], pa[2], pa[3], pa[4],
                    xc, yc, ic, pc[0], cc, pc[2], pc[3], pc[4],
                    xd, yd, id_, pd[0], pd[1], pd[2], pd[3], pd[4],
                    zbuf, out,
                )  # fmt: skip
                continue
            corners[0, 0, 0], corners[0, 0, 1] = i, j
            corners[0, 1, 0], corners[0, 1, 1] = i, k
            corners[0, 2, 0], corners[0, 2, 1] = i + 1, k
            corners[1, 0, 0], corners[1, 0, 1] = i, j
            corners[1, 1, 0], corners[1, 1, 1] = i + 1, k
            corners[1, 2, 0], corners[1, 2, 1] = i + 1, j
            for tri in range(2):  # near the camera: clip in the camera frame, then project
                for m in range(3):
                    r, q = corners[tri, m, 0], corners[tri, m, 1]
                    clip[m, 0], clip[m, 1], clip[m, 2] = points[r, q, 0], points[r, q, 1], points[r, q, 2]
                    clip[m, 3] = row_s[r]
                    clip[m, 4] = float(j) if q == j else j + 1.0
                    for a in range(3):
                        clip[m, 5 + a] = normals[r, q, a]
                _fill_clipped(clip, fx, fy, cx, cy, zbuf, out)
