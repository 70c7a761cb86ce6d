"""Render one endoscope frame of a phantom, with its ground truth.

Rays from the camera are marched through the lumen ring by ring: a ray leaves the
lumen between the two consecutive cross-section planes where its distance from the
centreline first exceeds the wall radius, and the crossing is refined linearly. The hit's
tube coordinates (s, theta) give albedo, analytic surface normals, and the instance
masks, so ground truth and pixels come from the same geometry. Shading: a light at the
camera with inverse-square falloff, Lambert plus specular highlights, vignetting, and
seeded sensor noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from pipeline.config import PhantomParams
from pipeline.phantom.anatomy import DS_MM, TEX_DS_MM, TEX_N_THETA, Anatomy, _theta_index, _wrap
from pipeline.phantom.camera import CameraModel, Pose
from schemas.vocab import InstanceClass

MAX_VIEW_MM = 160.0  # rays still inside the lumen beyond this are the dark far lumen
LUMEN_DEPTH_RADII = 3.5  # lumen mask: rays that reach this many normal radii ahead ...
LUMEN_DEEPEST_FRACTION = 0.75  # ... or, where the tube bends out of sight, 0.75 of the way to the deepest hit
LUMEN_MIN_RADII = 1.5  # no lumen when even the deepest hit is nearer than this (the tip faces the wall)
STENOSIS_VIEW_MM = 110.0  # the opening counts as visible when at most this far ahead
OPENING_MARGIN_MM = 1.5  # a ray must pass this far into the opening plane to belong to it

HAZE_COLOUR = np.array([0.85, 0.8, 0.75], np.float32)

BACKGROUND, LUMEN, STENOSIS = 0, 1, 2
FIRST_POLYP, FIRST_ULCER = 3, 5


@dataclass(frozen=True)
class InstanceInfo:
    instance_id: int
    instance_class: InstanceClass
    index: int  # 0-based index among the anatomy's lesions of that class


def instance_table(anatomy: Anatomy) -> tuple[InstanceInfo, ...]:
    """Every instance id a render of this anatomy can contain."""
    rows = [InstanceInfo(LUMEN, InstanceClass.LUMEN, 0), InstanceInfo(STENOSIS, InstanceClass.STENOSIS, 0)]
    rows += [InstanceInfo(FIRST_POLYP + i, InstanceClass.POLYP, i) for i in range(len(anatomy.polyps))]
    rows += [InstanceInfo(FIRST_ULCER + i, InstanceClass.ULCER, i) for i in range(len(anatomy.ulcers))]
    return tuple(rows)


@dataclass(frozen=True)
class RenderResult:
    rgb: np.ndarray  # (H, W, 3) uint8, RGB
    depth: np.ndarray  # (H, W) float32 z-depth in mm; 0 where the ray sees the far lumen
    instances: np.ndarray  # (H, W) uint8 instance ids (see instance_table)


BLOCK = 4  # cross-section planes per coarse marching block


def _ring_rows(anatomy: Anatomy, s_cam: float) -> tuple[np.ndarray, np.ndarray]:
    """Table rows of the cross-section planes to march through, dense near the tip, and
    the row stride at each (the planes thin out with distance)."""
    rows, strides = [], []
    end = min(anatomy.length_mm - DS_MM, s_cam + MAX_VIEW_MM)
    row = int(np.ceil(s_cam / DS_MM + 1e-9))
    while row * DS_MM <= end:
        dist = row * DS_MM - s_cam
        stride = 1 if dist < 25 else (2 if dist < 60 else 4)
        rows.append(row)
        strides.append(stride)
        row += stride
    return np.asarray(rows, dtype=np.int64), np.asarray(strides, dtype=np.int64)


class Scene:
    """One phantom seen through one camera, with the lookup tables marching needs.

    ``block_min[k]`` (for plane stride 1, 2, 4 as k = 0, 1, 2) is the smallest wall radius
    over the table rows of a block of BLOCK planes ending at a row, two theta bins either
    side: a ray whose distance from the centreline stays below it cannot leave the lumen in
    that block, so only the remaining rays are refined plane by plane.
    """

    def __init__(self, anatomy: Anatomy, camera: CameraModel, params: PhantomParams):
        self.anatomy, self.camera, self.params = anatomy, camera, params
        self.block_min = np.stack([_sliding_min(anatomy.radius, BLOCK * s + 1) for s in STRIDES])
        self.block_min_all = self.block_min.min(axis=2)
        self.surface = np.stack([anatomy.radius, anatomy.radius_ds, anatomy.radius_dtheta], -1).astype(np.float32)
        off_axis = camera.rays[:, 0] ** 2 + camera.rays[:, 1] ** 2
        self.vignette = (1 - params.vignetting * off_axis / off_axis.max()).astype(np.float32)


STRIDES = (1, 2, 4)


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


@njit(cache=True)
def _lambert(rays, wall, rows, theta, surface, normal, binormal, tangent):
    """Cosine between each ray and the analytic tube normal at its hit,
    n = -e_rho + (r_theta / r) e_theta + r_s T (the light sits at the camera)."""
    out = np.zeros(rays.shape[0], np.float32)
    for i in range(rays.shape[0]):
        if not wall[i]:
            continue
        row = rows[i]
        c, s = np.cos(theta[i]), np.sin(theta[i])
        k = surface[i, 2] / max(surface[i, 0], 1e-3)
        r_s = surface[i, 1]
        n = np.empty(3)
        for a in range(3):
            e_rho = c * normal[row, a] + s * binormal[row, a]
            e_th = -s * normal[row, a] + c * binormal[row, a]
            n[a] = -e_rho + k * e_th + r_s * tangent[row, a]
        norm = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
        cos = -(n[0] * rays[i, 0] + n[1] * rays[i, 1] + n[2] * rays[i, 2]) / norm
        out[i] = min(max(cos, 0.0), 1.0)
    return out


def march(scene: Scene, pose: Pose, s_cam: float, rays_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray distance t, arc length s and angle theta where each ray meets the wall.

    Rays that stay inside the lumen up to MAX_VIEW_MM get t = inf and s = inf.
    """
    anatomy = scene.anatomy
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

    rows, strides = _ring_rows(anatomy, s_cam)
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
        scene.block_min,
        scene.block_min_all,
        DS_MM,
        BLOCK,
        t_hit,
        s_hit,
        th_hit,
    )
    return t_hit, s_hit, th_hit


def opening_plane_mm(anatomy: Anatomy, s_cam: float) -> float | None:
    """Arc length of the stenosis opening the tip looks into, or None when none is ahead."""
    st = anatomy.stenosis
    plane = st.entry_mm if s_cam < st.entry_mm - OPENING_MARGIN_MM else st.exit_mm
    ahead = plane - s_cam
    return plane if OPENING_MARGIN_MM <= ahead <= STENOSIS_VIEW_MM else None


def instance_map(anatomy: Anatomy, s_cam: float, s_hit: np.ndarray, th_hit: np.ndarray) -> np.ndarray:
    """Instance ids per ray from the tube coordinates of its hit (flat, one per ray)."""
    ids = np.zeros(s_hit.shape, np.uint8)
    r0 = anatomy.normal_radius_mm
    deepest = float(s_hit.max()) - s_cam if s_hit.size else 0.0
    lumen = s_hit > s_cam + min(LUMEN_DEPTH_RADII * r0, LUMEN_DEEPEST_FRACTION * deepest)
    if deepest < LUMEN_MIN_RADII * r0:
        lumen[:] = False
    plane = opening_plane_mm(anatomy, s_cam)
    opening = (s_hit > plane + OPENING_MARGIN_MM) if plane is not None else np.zeros_like(lumen)
    ids[lumen & ~opening] = LUMEN
    ids[opening] = STENOSIS
    wall = np.isfinite(s_hit)
    for i, p in enumerate(anatomy.polyps):
        d = np.hypot(s_hit[wall] - p.s_mm, r0 * _wrap(th_hit[wall] - p.theta)) / p.radius_mm
        sel = np.flatnonzero(wall)[d < 0.92]
        ids[sel] = FIRST_POLYP + i
    for i, u in enumerate(anatomy.ulcers):
        d2 = ((s_hit[wall] - u.s_mm) / u.radius_s_mm) ** 2 + (
            r0 * _wrap(th_hit[wall] - u.theta) / u.radius_theta_mm
        ) ** 2
        sel = np.flatnonzero(wall)[d2 < 1.0]
        ids[sel] = FIRST_ULCER + i
    return ids


def render(scene: Scene, pose: Pose, s_cam: float, noise_seed: int, haze: float = 0.0) -> RenderResult:
    """RGB frame, z-depth and instance masks seen from ``pose``.

    ``haze`` in [0, 1] fogs and blurs the lens (the unusable first frames, and episodes of
    poor visibility); it changes the pixels only, never the ground truth.
    """
    anatomy, camera, params = scene.anatomy, scene.camera, scene.params
    rays_cam = camera.rays
    rays_world = rays_cam @ pose.rotation.T
    t_hit, s_hit, th_hit = march(scene, pose, s_cam, rays_world)
    wall = np.isfinite(t_hit)
    t = np.where(wall, t_hit, MAX_VIEW_MM)
    h, w = camera.height, camera.width

    # Analytic normal of the tube surface at the hit: -e_rho + (r_theta / r) e_theta + r_s T.
    rows = anatomy.row(np.where(wall, s_hit, 0.0))
    srow = (np.where(wall, s_hit, 0.0) / DS_MM).astype(np.float32).reshape(h, w)
    col = _theta_index(th_hit).astype(np.float32).reshape(h, w)
    surface = cv2.remap(scene.surface, col, srow, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP).reshape(-1, 3)
    lambert = _lambert(rays_world, wall, rows, th_hit, surface, anatomy.normal, anatomy.binormal, anatomy.tangent)

    tex_row = np.where(wall, s_hit, 0.0) / TEX_DS_MM
    tex_col = (th_hit + np.pi) * (TEX_N_THETA / (2 * np.pi))
    map_x = tex_col.reshape(h, w).astype(np.float32)
    map_y = tex_row.reshape(h, w).astype(np.float32)
    albedo = cv2.remap(anatomy.albedo, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    albedo = albedo.reshape(-1, 3)

    # Auto-exposure, as an endoscope processor does: the nearer wall sets the gain.
    exposure = 0.9 * float(np.percentile(t[wall], 35)) ** 2 if wall.any() else 1.0
    irradiance = np.where(wall, exposure / (t * t + params.light_falloff_eps_mm**2), 0.0).astype(np.float32)
    spec = params.specular_strength * lambert**params.specular_shininess * irradiance
    gain = (0.08 + 0.92 * lambert) * irradiance * scene.vignette
    img = (albedo * gain[:, None] + (spec * scene.vignette)[:, None]).reshape(h, w, 3)
    if haze > 0:
        img = cv2.GaussianBlur(img, (0, 0), 0.5 + 6 * haze)
        img = (1 - 0.7 * haze) * img + np.float32(0.7 * haze) * HAZE_COLOUR
    img = np.power(np.clip(img, 0, 1, dtype=np.float32), np.float32(1 / 2.2))
    noise = np.random.default_rng(noise_seed).standard_normal(img.shape, dtype=np.float32)
    img = img + np.float32(params.noise_sigma) * noise
    rgb = np.clip(np.rint(img * 255), 0, 255).astype(np.uint8)

    depth = np.where(wall, t_hit * rays_cam[:, 2], 0.0).astype(np.float32).reshape(h, w)
    ids = instance_map(anatomy, s_cam, s_hit, th_hit).reshape(h, w)
    return RenderResult(rgb, depth, ids)
