"""The reference renderer: rays marched through the lumen ring by ring.

A ray leaves the lumen between the two consecutive cross-section planes where its
distance from the centreline first exceeds the wall radius, and the crossing is refined
linearly; rays that run nearly across the lumen meet the local cylinder beside the tip.
It was the sample writer's renderer before the mesh rasteriser (``render.py``) and stays
as an independent computation of the same surface: the tests check the two against each
other, and ``endocausal bench render`` reports the speed-up over it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from pipeline.phantom.anatomy import DS_MM, _theta_index
from pipeline.phantom.camera import Pose
from pipeline.phantom.render import STRIDES, Scene, SurfaceHits, tube_normals, view_rows

BLOCK = 4  # cross-section planes per coarse marching block


class RayMarcher:
    """The marching tables of one phantom.

    ``block_min[k]`` (for plane stride 1, 2, 4 as k = 0, 1, 2) is the smallest wall radius
    over the table rows of a block of BLOCK planes ending at a row, two theta bins either
    side: a ray whose distance from the centreline stays below it cannot leave the lumen in
    that block, so only the remaining rays are refined plane by plane.
    """

    def __init__(self, scene: Scene):
        self.scene, self.anatomy = scene, scene.anatomy
        anatomy = scene.anatomy
        self.block_min = np.stack([_sliding_min(anatomy.radius, BLOCK * s + 1) for s in STRIDES])
        self.block_min_all = self.block_min.min(axis=2)

    def hits(self, pose: Pose, s_cam: float) -> SurfaceHits:
        """Where each pixel's ray meets the wall, in the rasteriser's form."""
        camera = self.scene.camera
        shape = (camera.height, camera.width)
        t_hit, s_hit, th_hit = march(self, pose, s_cam, camera.rays @ pose.rotation.T)
        wall = np.isfinite(t_hit)
        s_wall, th_wall = np.where(wall, s_hit, 0.0), np.where(wall, th_hit, 0.0)
        normal = tube_normals(self.anatomy, self.scene.surface, s_wall, th_wall) @ pose.rotation
        z = np.where(wall, t_hit * camera.rays[:, 2], np.inf).reshape(shape)
        col = _theta_index(th_wall).reshape(shape)
        return SurfaceHits(z, s_wall.reshape(shape), col, np.moveaxis(normal.reshape(shape + (3,)), -1, 0))


def _sliding_min(radius: np.ndarray, window: int) -> np.ndarray:
    out = radius.copy()
    for k in range(1, window):
        out[k:] = np.minimum(out[k:], radius[:-k])
    theta_min = out.copy()
    for k in (-2, -1, 1, 2):
        theta_min = np.minimum(theta_min, np.roll(out, k, axis=1))
    return theta_min


@njit(cache=True)
def _plane_distance(row, o, d, centre, tangent, normal, binormal):
    """Ray parameter t, in-plane offset (u, v) from the centreline and direction cosine
    of one ray at one cross-section plane."""
    denom = d[0] * tangent[row, 0] + d[1] * tangent[row, 1] + d[2] * tangent[row, 2]
    num = (
        (centre[row, 0] - o[0]) * tangent[row, 0]
        + (centre[row, 1] - o[1]) * tangent[row, 1]
        + (centre[row, 2] - o[2]) * tangent[row, 2]
    )
    t = num / max(denom, 1e-6)
    q0 = o[0] - centre[row, 0] + t * d[0]
    q1 = o[1] - centre[row, 1] + t * d[1]
    q2 = o[2] - centre[row, 2] + t * d[2]
    u = q0 * normal[row, 0] + q1 * normal[row, 1] + q2 * normal[row, 2]
    v = q0 * binormal[row, 0] + q1 * binormal[row, 1] + q2 * binormal[row, 2]
    return t, u, v, denom


@njit(cache=True)
def _wall_margin(row, u, v, radius):
    """Angle, theta bin and wall margin (radius minus distance) of an in-plane offset."""
    theta = np.arctan2(v, u)
    n_theta = radius.shape[1]
    col = (theta + np.pi) * (n_theta / (2 * np.pi))
    lo = int(np.floor(col))
    frac = col - lo
    lo = lo % n_theta
    wall = radius[row, lo] * (1 - frac) + radius[row, (lo + 1) % n_theta] * frac
    return theta, lo, wall - np.sqrt(u * u + v * v)


@njit(cache=True)
def _march_kernel(
    rays,
    march_mask,
    o,
    s_cam,
    margin0,
    rho0,
    rows,
    stride_index,
    centre,
    tangent,
    normal,
    binormal,
    radius,
    block_min,
    block_min_all,
    ds,
    block,
    t_hit,
    s_hit,
    th_hit,
):
    """Per ray: skip whole blocks of planes that provably stay inside the lumen (first
    against the block's smallest radius, then its theta-resolved one), refine the rest
    plane by plane, and interpolate the crossing linearly in the wall margin."""
    n_rows = rows.shape[0]
    for i in range(rays.shape[0]):
        if not march_mask[i]:
            continue
        d = rays[i]
        f_prev, rho_prev, t_prev, s_prev = margin0, rho0, 0.0, s_cam
        prev_row, f_known = -1, True
        j = 0
        while j < n_rows:
            last = min(j + block, n_rows) - 1
            row = rows[last]
            t, u, v, denom = _plane_distance(row, o, d, centre, tangent, normal, binormal)
            rho = np.sqrt(u * u + v * v)
            if last - j + 1 == block and denom > 1e-3 and t >= t_prev:
                reach = max(rho, rho_prev)
                k = stride_index[last]
                if reach < block_min_all[k, row]:
                    rho_prev, t_prev, s_prev, prev_row, f_known = rho, t, row * ds, row, False
                    j = last + 1
                    continue
                theta, col, f = _wall_margin(row, u, v, radius)
                if reach < block_min[k, row, col]:
                    f_prev, rho_prev, t_prev, s_prev, prev_row, f_known = f, rho, t, row * ds, row, True
                    j = last + 1
                    continue
            if not f_known:
                _, up, vp, _ = _plane_distance(prev_row, o, d, centre, tangent, normal, binormal)
                f_prev = _wall_margin(prev_row, up, vp, radius)[2]
                f_known = True
            hit = False
            for jj in range(j, last + 1):
                row = rows[jj]
                t, u, v, denom = _plane_distance(row, o, d, centre, tangent, normal, binormal)
                theta, col, f = _wall_margin(row, u, v, radius)
                if f <= 0 or denom <= 1e-3 or t < t_prev:
                    alpha = min(max(f_prev / max(f_prev - f, 1e-9), 0.0), 1.0)
                    t_hit[i] = t_prev + alpha * (t - t_prev)
                    s_hit[i] = s_prev + alpha * (row * ds - s_prev)
                    th_hit[i] = theta
                    hit = True
                    break
                f_prev, rho_prev, t_prev, s_prev = f, np.sqrt(u * u + v * v), t, row * ds
            if hit:
                break
            j = last + 1


def march(
    marcher: RayMarcher, pose: Pose, s_cam: float, rays_world: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray distance t, arc length s and angle theta where each ray meets the wall.

    Rays that stay inside the lumen up to MAX_VIEW_MM get t = inf and s = inf.
    """
    anatomy = marcher.anatomy
    n = rays_world.shape[0]
    t_hit = np.full(n, np.inf)
    s_hit = np.full(n, np.inf)
    th_hit = np.zeros(n)
    o = pose.position
    c0, t0, n0, b0 = anatomy.frame_at(s_cam)
    q0 = o - c0
    lat = np.array([q0 @ n0, q0 @ b0])
    theta0 = np.arctan2(lat[1], lat[0])
    rho0 = float(np.hypot(*lat))
    margin0 = float(anatomy.radius_at(s_cam, theta0)) - rho0

    # Rays that run nearly across the lumen leave it beside the tip: intersect the
    # local cylinder directly.
    side = rays_world @ t0 < 0.12
    if side.any():
        d = rays_world[side]
        dp = d - np.outer(d @ t0, t0)
        qp = q0 - (q0 @ t0) * t0
        a = np.einsum("ij,ij->i", dp, dp)
        bq = dp @ qp
        radius = np.full(len(d), anatomy.radius_at(s_cam, theta0))
        for _ in range(3):
            tt = (-bq + np.sqrt(np.maximum(bq * bq - a * (qp @ qp - radius * radius), 0))) / np.maximum(a, 1e-12)
            p = qp + tt[:, None] * dp
            theta = np.arctan2(p @ b0, p @ n0)
            ss = s_cam + tt * (d @ t0)
            radius = anatomy.radius_at(ss, theta)
        idx = np.flatnonzero(side)
        t_hit[idx], s_hit[idx], th_hit[idx] = tt, ss, theta

    rows, strides = view_rows(anatomy, s_cam)
    stride_index = np.searchsorted(np.asarray(STRIDES), strides)
    _march_kernel(
        np.ascontiguousarray(rays_world),
        ~side,
        o,
        float(s_cam),
        margin0,
        rho0,
        rows,
        stride_index,
        anatomy.centre,
        anatomy.tangent,
        anatomy.normal,
        anatomy.binormal,
        anatomy.radius,
        marcher.block_min,
        marcher.block_min_all,
        DS_MM,
        BLOCK,
        t_hit,
        s_hit,
        th_hit,
    )
    return t_hit, s_hit, th_hit
