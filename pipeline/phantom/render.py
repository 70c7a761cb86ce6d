"""Render one endoscope frame of a phantom, with its ground truth.

The tube's radius table is a mesh (one vertex per table sample); ``raster.py`` finds, per
pixel, the nearest surface and its tube coordinates (s, theta). Those give albedo,
analytic surface normals and the instance masks, so ground truth and pixels come from the
same geometry. Shading: a light at the camera with inverse-square falloff, Lambert plus
specular highlights, vignetting, and seeded sensor noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from pipeline.config import DeformationShift, PhantomParams, ReflectionShift
from pipeline.phantom.anatomy import DS_MM, N_THETA, TEX_DS_MM, TEX_N_THETA, Anatomy, _bilinear
from pipeline.phantom.camera import CameraModel, Pose
from pipeline.phantom.raster import rasterise_tube
from pipeline.phantom.shifts import specular, wall_motion, wet_film
from schemas.vocab import InstanceClass

MAX_VIEW_MM = 160.0  # rays still inside the lumen beyond this are the dark far lumen
LUMEN_DEPTH_RADII = 3.5  # lumen mask: rays that reach this many normal radii ahead ...
LUMEN_DEEPEST_FRACTION = 0.75  # ... or, where the tube bends out of sight, 0.75 of the way to the deepest hit
LUMEN_MIN_RADII = 1.5  # no lumen when even the deepest hit is nearer than this (the tip faces the wall)
STENOSIS_VIEW_MM = 110.0  # the opening counts as visible when at most this far ahead
OPENING_MARGIN_MM = 1.5  # a ray must pass this far into the opening plane to belong to it

HAZE_COLOUR = np.array([0.85, 0.8, 0.75], np.float32)
FILM_SEED = 20_261_217  # the reflection shift's wet film (the same on every phantom)
GLINT_SHININESS = 6.0  # the film's glints fade away from normal incidence this fast
NO_FILM = np.zeros((2, 3), np.float32)  # the film texture of a scene without one (never read)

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


STRIDES = (1, 2, 4)  # row strides of the mesh: every table row near the tip, then every 2nd and 4th
BEHIND_RADII = 1.5  # the mesh starts this many normal radii behind the tip (the wall beside a bent tip)


def view_rows(anatomy: Anatomy, s_cam: float) -> tuple[np.ndarray, np.ndarray]:
    """Table rows of the cross-sections ahead of the tip, dense near it, and the row stride
    at each (they thin out with distance)."""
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


@dataclass(frozen=True)
class SurfaceHits:
    """Where each pixel's ray first meets the wall: z-depth (inf where it sees the far
    lumen), arc length s, column (theta index, 0..N_THETA) and surface normal (camera
    frame, not normalised) of the hit; (H, W) each, the normal (3, H, W)."""

    z: np.ndarray
    s: np.ndarray
    col: np.ndarray
    normal: np.ndarray

    @property
    def wall(self) -> np.ndarray:
        return np.isfinite(self.z)


def tube_normals(anatomy: Anatomy, surface: np.ndarray, s_mm: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Unit normals (..., 3, world frame, pointing into the lumen) of the wall at (s, theta):
    the analytic n = -e_rho + (r_theta / r) e_theta + r_s T of the radius table, bilinear in
    it, with the frame of the nearest centreline sample."""
    row, col = np.asarray(s_mm) / DS_MM, (np.asarray(theta) + np.pi) * (N_THETA / (2 * np.pi))
    r, r_s, r_theta = (_bilinear(surface[..., k], row, col) for k in range(3))
    nearest = anatomy.row(s_mm)
    cos, sin = np.cos(theta)[..., None], np.sin(theta)[..., None]
    normal, binormal = anatomy.normal[nearest], anatomy.binormal[nearest]
    e_rho, e_theta = cos * normal + sin * binormal, cos * binormal - sin * normal
    n = -e_rho + (r_theta / np.maximum(r, 1e-3))[..., None] * e_theta + r_s[..., None] * anatomy.tangent[nearest]
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


class Scene:
    """One phantom seen through one camera: the tube mesh (every radius-table sample a
    vertex, with its normal) and the per-pixel constants of shading. Under a deformation
    shift the wall moves: each frame's mesh is the moved wall's (``moved_mesh``)."""

    def __init__(self, anatomy: Anatomy, camera: CameraModel, params: PhantomParams):
        self.anatomy, self.camera, self.params = anatomy, camera, params
        self.theta = np.linspace(-np.pi, np.pi, N_THETA, endpoint=False)
        ring = np.cos(self.theta)[None, :, None] * anatomy.normal[:, None, :]
        self.ring = ring + np.sin(self.theta)[None, :, None] * anatomy.binormal[:, None, :]
        self.vertices = anatomy.centre[:, None, :] + anatomy.radius[..., None] * self.ring  # (n, N_THETA, 3) world mm
        self.surface = np.stack([anatomy.radius, anatomy.radius_ds, anatomy.radius_dtheta], -1)
        self.s_grid = np.broadcast_to((np.arange(anatomy.n_rows) * DS_MM)[:, None], anatomy.radius.shape)
        self.theta_grid = np.broadcast_to(self.theta, anatomy.radius.shape)
        self.normals = tube_normals(anatomy, self.surface, self.s_grid, self.theta_grid)
        self.motion = params.shift if isinstance(params.shift, DeformationShift) else None
        reflection = params.shift if isinstance(params.shift, ReflectionShift) else None
        self.specular_strength, self.specular_shininess = specular(
            params.specular_strength, params.specular_shininess, params.shift
        )
        self.texture = padded_texture(anatomy.albedo)
        film = wet_film(anatomy.albedo.shape[:2], FILM_SEED) if reflection and reflection.glare > 0 else None
        self.film = None if film is None else padded_texture(film)
        off_axis = camera.rays[:, 0] ** 2 + camera.rays[:, 1] ** 2
        vignette = 1 - params.vignetting * off_axis / off_axis.max()
        self.vignette = vignette.astype(np.float32).reshape(camera.height, camera.width)
        self.rays = np.ascontiguousarray(camera.rays.T.reshape(3, camera.height, camera.width), np.float32)
        self.highlight_table = _power_table(self.specular_shininess)
        self.glint_table = _power_table(GLINT_SHININESS)

    def wall_radius(self, rows: np.ndarray, frame: int) -> np.ndarray:
        """The wall's radius (len(rows), N_THETA) at table ``rows`` in ``frame``."""
        radius = self.anatomy.radius[rows]
        if self.motion is None:
            return radius
        return radius * wall_motion(self.motion, rows[:, None] * DS_MM, self.theta[None, :], frame)[0]

    def moved_mesh(self, rows: np.ndarray, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Vertices and normals of the mesh with ``rows`` moved to where the wall is in ``frame``
        (a deformation shift: radius times f(s, theta, t), its derivatives by the product rule)."""
        if self.motion is None:
            return self.vertices, self.normals
        factor, d_s, d_theta = wall_motion(self.motion, rows[:, None] * DS_MM, self.theta[None, :], frame)
        r, r_s, r_theta = (self.surface[rows, :, k] for k in range(3))
        surface = self.surface.copy()
        surface[rows] = np.stack([r * factor, r_s * factor + r * d_s, r_theta * factor + r * d_theta], -1)
        vertices, normals = self.vertices.copy(), self.normals.copy()
        vertices[rows] = self.anatomy.centre[rows, None, :] + surface[rows, :, :1] * self.ring[rows]
        normals[rows] = tube_normals(self.anatomy, surface, self.s_grid[rows], self.theta_grid[rows])
        return vertices, normals

    def hits(self, pose: Pose, s_cam: float, frame: int = 0) -> SurfaceHits:
        """Rasterise the mesh (as it is in ``frame``) from ``BEHIND_RADII`` behind the tip to ``MAX_VIEW_MM`` ahead."""
        ahead, _ = view_rows(self.anatomy, s_cam)
        first = int(ahead[0]) if ahead.size else self.anatomy.n_rows - 1
        behind = np.arange(max(0, int((s_cam - BEHIND_RADII * self.anatomy.normal_radius_mm) / DS_MM)), first)
        rows = np.concatenate([behind, ahead])
        vertices, normals = self.moved_mesh(rows, frame)
        cam = self.camera
        z = np.full((cam.height, cam.width), np.inf)
        out = np.zeros((5, cam.height, cam.width), np.float32)
        rasterise_tube(
            vertices, normals, rows, rows * DS_MM, pose.position, pose.rotation,
            cam.fx, cam.fy, cam.cx, cam.cy, z, out,
        )  # fmt: skip
        return SurfaceHits(z, out[0], out[1], out[2:])


LUT_STEPS = 4096  # steps of the specular power's table (linearly interpolated)
# x ** (1 / 2.2) = w ** (8 / 2.2) with w = x ** (1 / 8) (three square roots): smooth on [0, 1],
# so a degree-6 polynomial (Chebyshev fit, written out so every machine has the same bits)
# is within 0.005 of an 8-bit level of the power everywhere, dark tones included.
GAMMA_POLY = (
    -1.9212323723677427e-05, 0.0012720364081265922, -0.023055931161759816, 0.26349774153772576,
    0.9510646856083087, -0.24347288896094954, 0.05072354944292497,
)  # fmt: skip


def _power_table(exponent: float) -> np.ndarray:
    """x ** exponent on [0, 1] in LUT_STEPS steps (float32), for _lookup."""
    return ((np.arange(LUT_STEPS + 2) / LUT_STEPS).clip(0, 1) ** exponent).astype(np.float32)


@njit(cache=True, inline="always")
def _lookup(table, x):
    """A table of _power_table at x in [0, 1], linearly interpolated."""
    f = x * np.float32(LUT_STEPS)
    k = int(f)
    f -= np.float32(k)
    return table[k] + (table[k + 1] - table[k]) * f


def padded_texture(texture: np.ndarray) -> np.ndarray:
    """``texture`` (rows, TEX_N_THETA, ...) with its first two columns repeated after the last,
    so a bilinear lookup at any column in [0, TEX_N_THETA] reads it without wrapping (C-contiguous)."""
    return np.ascontiguousarray(np.concatenate([texture, texture[:, :2]], axis=1))


@njit(cache=True, inline="always")
def _bilinear_weights(n_rows, mx, my):
    """The texel (i0, j0) at the top left of (mx, my) in a padded texture of ``n_rows`` rows
    (mx in [0, TEX_N_THETA], my in [0, n_rows - 1]) and the weights of its four corners."""
    one = np.float32(1.0)
    i0, j0 = min(int(my), n_rows - 2), int(mx)
    fx, fy = mx - np.float32(j0), min(my - np.float32(i0), one)
    return i0, j0, (one - fx) * (one - fy), fx * (one - fy), (one - fx) * fy, fx * fy


@njit(cache=True, inline="always")
def _texel(texture, mx, my):
    """Bilinear lookup (RGB) in a padded texture, texel units."""
    i0, j0, w00, w01, w10, w11 = _bilinear_weights(texture.shape[0], mx, my)
    top, bottom = texture[i0], texture[i0 + 1]
    r = top[j0, 0] * w00 + top[j0 + 1, 0] * w01 + bottom[j0, 0] * w10 + bottom[j0 + 1, 0] * w11
    g = top[j0, 1] * w00 + top[j0 + 1, 1] * w01 + bottom[j0, 1] * w10 + bottom[j0 + 1, 1] * w11
    b = top[j0, 2] * w00 + top[j0 + 1, 2] * w01 + bottom[j0, 2] * w10 + bottom[j0 + 1, 2] * w11
    return r, g, b


@njit(cache=True, inline="always")
def _texel_mono(texture, mx, my):
    """Bilinear lookup in a padded one-channel texture, wrapping along s (the film flows)."""
    one, n_rows = np.float32(1.0), texture.shape[0]
    my = my % np.float32(n_rows)
    i0, j0 = min(int(my), n_rows - 1), int(mx)
    i1 = i0 + 1 if i0 + 1 < n_rows else 0
    fx, fy = mx - np.float32(j0), my - np.float32(i0)
    top = texture[i0, j0] * (one - fx) + texture[i0, j0 + 1] * fx
    return top + (texture[i1, j0] * (one - fx) + texture[i1, j0 + 1] * fx - top) * fy


@njit(cache=True)
def _frame_stats(z, s, rz, samples):
    """One pass over the rasterised surface before shading: the auto-exposure's ray lengths
    (wall pixels of every second row and column, into ``samples``), whether every pixel
    sees the wall, and the deepest arc length seen. Returns (n_samples, all_wall, s_max)."""
    height, width = z.shape
    n, all_wall, s_max = 0, True, -np.inf
    for y in range(height):
        for x in range(width):
            if np.isfinite(z[y, x]):
                s_max = max(s_max, s[y, x])
                if y % 2 == 0 and x % 2 == 0:
                    samples[n] = z[y, x] / rz[y, x]
                    n += 1
            else:
                all_wall = False
    return n, all_wall, s_max


@njit(cache=True)
def _shade_frame(
    z, s, col, normal, rays, vignette, texture, exposure, eps2, spec_strength, highlight_table,
    film, glare, flow, glint_table, linear, depth,
):  # fmt: skip
    """Linear RGB (H, W, 3) into ``linear``, in one pass: albedo (bilinear in the padded ``texture``)
    times Lambert with a light at the camera (inverse-square falloff), plus specular
    highlights (and, where ``glare`` > 0, the glints of the wet ``film`` texture shifted
    ``flow`` texels along the wall), vignetted; black where the ray sees the far lumen
    (there the depth is inf and the light does not reach). ``depth`` gets the z-depth, 0
    for the far lumen."""
    height, width = z.shape
    tex_x, tex_y = np.float32(TEX_N_THETA / N_THETA), np.float32(1.0 / TEX_DS_MM)
    for y in range(height):
        for x in range(width):
            zz = z[y, x]
            if not np.isfinite(zz):
                depth[y, x] = 0.0
                linear[y, x, 0] = linear[y, x, 1] = linear[y, x, 2] = 0.0
                continue
            depth[y, x] = zz
            nx, ny, nz = normal[0, y, x], normal[1, y, x], normal[2, y, x]
            cos = -(nx * rays[0, y, x] + ny * rays[1, y, x] + nz * rays[2, y, x])
            cos /= np.sqrt(nx * nx + ny * ny + nz * nz + np.float32(1e-12))
            lambert = min(max(cos, np.float32(0.0)), np.float32(1.0))
            t = np.float32(zz) / rays[2, y, x]
            irradiance = exposure / (t * t + eps2) * vignette[y, x]
            mx, my = col[y, x] * tex_x, s[y, x] * tex_y
            highlight = _lookup(highlight_table, lambert)
            if glare > 0:
                highlight += glare * _texel_mono(film, mx, my - flow) * _lookup(glint_table, lambert)
            spec = spec_strength * highlight * irradiance
            gain = (np.float32(0.08) + np.float32(0.92) * lambert) * irradiance
            r, g, b = _texel(texture, mx, my)
            linear[y, x, 0], linear[y, x, 1], linear[y, x, 2] = r * gain + spec, g * gain + spec, b * gain + spec


@njit(cache=True)
def _encode_frame(linear, noise, sigma, rgb):
    """Gamma-encode (2.2) a linear image (H, W, 3) clipped to [0, 1], add sensor noise and
    quantise to 8 bits; branch-free, so it runs in SIMD lanes."""
    c0, c1, c2, c3, c4, c5, c6 = [np.float32(c) for c in GAMMA_POLY]
    flat_in, flat_out = linear.reshape(-1), rgb.reshape(-1)
    for i in range(flat_in.shape[0]):
        x = min(max(flat_in[i], np.float32(0.0)), np.float32(1.0))
        w = np.sqrt(np.sqrt(np.sqrt(x)))
        encoded = c0 + w * (c1 + w * (c2 + w * (c3 + w * (c4 + w * (c5 + w * c6)))))
        v = (encoded + sigma * noise[i]) * np.float32(255.0) + np.float32(0.5)
        flat_out[i] = np.uint8(min(max(v, np.float32(0.0)), np.float32(255.0)))


_NOISE_POOLS: dict[int, np.ndarray] = {}


def sensor_noise(size: int, seed: int) -> np.ndarray:
    """Unit Gaussian sensor noise for one frame of ``size`` values: a seeded window into a
    pool of eight frames' worth drawn once per process (drawing it anew each frame would
    cost as much as the rest of the render)."""
    pool = _NOISE_POOLS.get(size)
    if pool is None:
        pool = _NOISE_POOLS[size] = np.random.default_rng(20_251_216).standard_normal(8 * size, dtype=np.float32)
    start = int(np.random.default_rng(seed).integers(0, pool.size - size + 1))
    return pool[start : start + size]


def opening_plane_mm(anatomy: Anatomy, s_cam: float) -> float | None:
    """Arc length of the stenosis opening the tip looks into, or None when none is ahead."""
    st = anatomy.stenosis
    plane = st.entry_mm if s_cam < st.entry_mm - OPENING_MARGIN_MM else st.exit_mm
    ahead = plane - s_cam
    return plane if OPENING_MARGIN_MM <= ahead <= STENOSIS_VIEW_MM else None


@njit(cache=True, inline="always")
def _wrap_angle(angle):
    """An angle difference in (-2 pi, 2 pi) wrapped to [-pi, pi)."""
    if angle >= np.pi:
        return angle - 2 * np.pi
    if angle < -np.pi:
        return angle + 2 * np.pi
    return angle


@njit(cache=True)
def _instances(z, s, col, lumen_from, opening_from, r0, polyps, ulcers, ids):
    """Instance id per pixel from the tube coordinates of its hit: the opening beyond
    ``opening_from``, the lumen beyond ``lumen_from`` (rays that see the far lumen count as
    infinitely deep), then polyps and ulcers by their footprint on the wall."""
    height, width = z.shape
    for y in range(height):
        for x in range(width):
            wall = np.isfinite(z[y, x])
            depth = s[y, x] if wall else np.inf
            v = STENOSIS if depth > opening_from else (LUMEN if depth > lumen_from else BACKGROUND)
            if wall:
                theta = col[y, x] * (2 * np.pi / N_THETA) - np.pi
                for i in range(polyps.shape[0]):
                    ds = s[y, x] - polyps[i, 0]
                    reach = 0.92 * polyps[i, 2]
                    if abs(ds) < reach and (ds * ds + (r0 * _wrap_angle(theta - polyps[i, 1])) ** 2) < reach * reach:
                        v = FIRST_POLYP + i
                for i in range(ulcers.shape[0]):
                    ds = (s[y, x] - ulcers[i, 0]) / ulcers[i, 2]
                    if abs(ds) < 1.0 and ds * ds + (r0 * _wrap_angle(theta - ulcers[i, 1]) / ulcers[i, 3]) ** 2 < 1.0:
                        v = FIRST_ULCER + i
            ids[y, x] = v


def instance_ids(
    anatomy: Anatomy, s_cam: float, hits: SurfaceHits, all_wall: bool | None = None, s_max: float | None = None
) -> np.ndarray:
    """Instance ids (H, W) of one view (see instance_table).

    Lumen: hits at least LUMEN_DEPTH_RADII normal radii ahead, or, where the tube bends out
    of sight, LUMEN_DEEPEST_FRACTION of the way to the deepest hit; none when even that is
    nearer than LUMEN_MIN_RADII. Opening: hits OPENING_MARGIN_MM past the opening plane.
    ``all_wall`` and ``s_max`` (every pixel sees the wall; the deepest arc length seen) are
    computed when not given."""
    r0 = anatomy.normal_radius_mm
    if all_wall is None or s_max is None:
        all_wall, s_max = bool(hits.wall.all()), float(hits.s.max())
    deepest = s_max - s_cam if all_wall else np.inf
    lumen_from = s_cam + min(LUMEN_DEPTH_RADII * r0, LUMEN_DEEPEST_FRACTION * deepest)
    if deepest < LUMEN_MIN_RADII * r0:
        lumen_from = np.inf
    plane = opening_plane_mm(anatomy, s_cam)
    opening_from = plane + OPENING_MARGIN_MM if plane is not None else np.inf
    polyps = np.array([(p.s_mm, p.theta, p.radius_mm) for p in anatomy.polyps], float).reshape(-1, 3)
    ulcers = np.array([(u.s_mm, u.theta, u.radius_s_mm, u.radius_theta_mm) for u in anatomy.ulcers], float)
    ids = np.empty(hits.z.shape, np.uint8)
    _instances(hits.z, hits.s, hits.col, lumen_from, opening_from, r0, polyps, ulcers.reshape(-1, 4), ids)
    return ids


def render(
    scene: Scene,
    pose: Pose,
    s_cam: float,
    noise_seed: int,
    haze: float = 0.0,
    hits: SurfaceHits | None = None,
    frame: int = 0,
) -> RenderResult:
    """RGB frame, z-depth and instance masks seen from ``pose``.

    ``haze`` in [0, 1] fogs and blurs the lens (the unusable first frames, and episodes of
    poor visibility); it changes the pixels only, never the ground truth. ``hits`` replaces
    the rasterised surface (the reference ray marcher's, in tests and benchmarks). ``frame``
    is the frame's index in its episode: the time of a moving wall or wet film (zero-shot shifts).
    """
    anatomy, params = scene.anatomy, scene.params
    hits = scene.hits(pose, s_cam, frame) if hits is None else hits
    z = np.ascontiguousarray(hits.z, np.float64)
    s, col = np.ascontiguousarray(hits.s, np.float32), np.ascontiguousarray(hits.col, np.float32)
    normal = np.ascontiguousarray(hits.normal, np.float32)
    height, width = z.shape

    # Auto-exposure, as an endoscope processor does: the nearer wall sets the gain (read on
    # every second pixel of every second row).
    samples = np.empty(((height + 1) // 2) * ((width + 1) // 2))
    n, all_wall, s_max = _frame_stats(z, s, scene.rays[2], samples)
    exposure = 0.9 * float(np.percentile(samples[:n], 35)) ** 2 if n else 1.0
    noise = sensor_noise(height * width * 3, noise_seed)
    sigma = np.float32(params.noise_sigma)
    linear = np.empty((height, width, 3), np.float32)
    depth = np.empty((height, width), np.float32)
    if scene.film is None:
        film, glare, flow = NO_FILM, np.float32(0), np.float32(0)
    else:  # the wet film flows along the wall
        film, glare = scene.film, np.float32(params.shift.glare)
        flow = np.float32(params.shift.glare_speed_mm_per_frame * frame / TEX_DS_MM)
    _shade_frame(
        z, s, col, normal, scene.rays, scene.vignette, scene.texture, np.float32(exposure),
        np.float32(params.light_falloff_eps_mm**2), np.float32(scene.specular_strength), scene.highlight_table,
        film, glare, flow, scene.glint_table, linear, depth,
    )  # fmt: skip
    if haze > 0:
        linear = cv2.GaussianBlur(linear, (0, 0), 0.5 + 6 * haze)
        linear = np.ascontiguousarray((1 - 0.7 * haze) * linear + np.float32(0.7 * haze) * HAZE_COLOUR, np.float32)
    rgb = np.empty((height, width, 3), np.uint8)
    _encode_frame(linear, noise, sigma, rgb)
    hits = SurfaceHits(z, s, col, normal)
    return RenderResult(rgb, depth, instance_ids(anatomy, s_cam, hits, all_wall, s_max))
