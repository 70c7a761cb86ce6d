"""Procedural phantom anatomy: a lumen along a curved centreline, described in tube
coordinates (arc length s, angle theta) so that rendering and ground truth are lookups.

The wall radius r(s, theta) is tabulated on a regular grid and holds every shape cue:
haustral folds (colon), the stenosis with its opening cross-section, raised polyps and
shallow ulcers. The albedo texture lives on the same (s, theta) grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.config import OrganParams, PhantomParams
from schemas.vocab import OpeningShape, Organ

DS_MM = 0.5  # radius-table and centreline sampling along s
N_THETA = 256  # radius-table samples around the circumference
TEX_DS_MM = 0.25  # texture resolution along s
TEX_N_THETA = 512  # texture resolution around the circumference
START_MM = 8.0  # where the endoscope tip starts
STENOSIS_AT = 0.58  # stenosis centre as a fraction of the phantom length
SHOULDER_FRACTION = 0.6  # the narrowing's shoulders either side, as a fraction of the stenosis length
MAX_THROAT_FRACTION = 0.92  # an (eccentric) opening stays inside this share of the normal radius
BEND_KEEP_CLEAR_MM = 25.0  # no bend or occluding fold this near the entrance or the stenosis
BEND_GAP_MM = 10.0  # bends are separate flexures: straight lumen at least this long between two
FOLD_WIDTH_MM = (1.5, 3.0)  # an occluding fold's half-thickness along the lumen


@dataclass(frozen=True)
class Polyp:
    s_mm: float
    theta: float
    radius_mm: float
    height_mm: float


@dataclass(frozen=True)
class Ulcer:
    s_mm: float
    theta: float
    radius_s_mm: float
    radius_theta_mm: float
    depth_mm: float = 0.4


@dataclass(frozen=True)
class OccludingFold:
    """A deep semilunar fold at ``s_mm`` on the ``theta`` side that hides part of the lumen beyond it."""

    s_mm: float
    theta: float
    depth: float  # fraction of the radius
    width_mm: float


@dataclass(frozen=True)
class Bend:
    """A flexure of the centreline: it turns by ``angle_deg`` over ``length_mm`` around ``s_mm``,
    toward ``direction`` (radians in the local N-B plane)."""

    s_mm: float
    length_mm: float
    angle_deg: float
    direction: float


@dataclass(frozen=True)
class Stenosis:
    s_mm: float
    length_mm: float
    shape: OpeningShape
    throat_radius_mm: np.ndarray  # (N_THETA,) radius of the opening cross-section
    offset_mm: tuple[float, float] = (0.0, 0.0)  # the opening's centre off the lumen axis, in the local (N, B) plane

    @property
    def entry_mm(self) -> float:
        return self.s_mm - self.length_mm / 2

    @property
    def exit_mm(self) -> float:
        return self.s_mm + self.length_mm / 2

    @property
    def normal_lumen_mm(self) -> float:
        """Where the distal shoulder ends: from here on the wall no longer narrows."""
        return self.exit_mm + SHOULDER_FRACTION * self.length_mm


@dataclass(frozen=True)
class Anatomy:
    organ: Organ
    normal_radius_mm: float
    length_mm: float
    centre: np.ndarray  # (n, 3) centreline points, world mm
    tangent: np.ndarray  # (n, 3) unit tangents T
    normal: np.ndarray  # (n, 3) parallel-transported N (image right at zero bend)
    binormal: np.ndarray  # (n, 3) B = T x N (image down at zero bend)
    radius: np.ndarray  # (n, N_THETA) wall radius table
    radius_ds: np.ndarray  # (n, N_THETA) d r / d s
    radius_dtheta: np.ndarray  # (n, N_THETA) d r / d theta
    albedo: np.ndarray  # (n_tex, TEX_N_THETA, 3) float32 linear RGB
    polyps: tuple[Polyp, ...]
    ulcers: tuple[Ulcer, ...]
    stenosis: Stenosis
    bends: tuple[Bend, ...] = ()
    folds: tuple[OccludingFold, ...] = ()

    @property
    def n_rows(self) -> int:
        return self.centre.shape[0]

    def row(self, s_mm: float | np.ndarray) -> np.ndarray:
        """Nearest radius-table row of arc length(s)."""
        return np.clip(np.rint(np.asarray(s_mm) / DS_MM).astype(np.int64), 0, self.n_rows - 1)

    def frame_at(self, s_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Centre, T, N, B at arc length s, linearly interpolated and re-orthonormalised."""
        x = float(np.clip(s_mm / DS_MM, 0, self.n_rows - 1.000001))
        i, f = int(x), x - int(x)
        lerp = lambda a: a[i] * (1 - f) + a[i + 1] * f  # noqa: E731
        c, t, n = lerp(self.centre), lerp(self.tangent), lerp(self.normal)
        t = t / np.linalg.norm(t)
        n = n - (n @ t) * t
        n = n / np.linalg.norm(n)
        return c, t, n, np.cross(t, n)

    def radius_at(self, s_mm: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Wall radius at (s, theta), bilinear in the table."""
        return _bilinear(self.radius, np.asarray(s_mm) / DS_MM, _theta_index(theta))


def _theta_index(theta: np.ndarray) -> np.ndarray:
    return (np.asarray(theta) + np.pi) * (N_THETA / (2 * np.pi))


def _bilinear(table: np.ndarray, row: np.ndarray, col: np.ndarray) -> np.ndarray:
    """Bilinear lookup, clamped along rows and periodic along columns."""
    n_rows, n_cols = table.shape
    row = np.clip(row, 0, n_rows - 1.000001)
    r0 = row.astype(np.int64)
    fr = row - r0
    c0 = np.floor(col).astype(np.int64)
    fc = col - c0
    c0 %= n_cols
    c1 = (c0 + 1) % n_cols
    top = table[r0, c0] * (1 - fc) + table[r0, c1] * fc
    bottom = table[r0 + 1, c0] * (1 - fc) + table[r0 + 1, c1] * fc
    return top * (1 - fr) + bottom * fr


def opening_profile(shape: OpeningShape, mean_radius: float, rng: np.random.Generator) -> np.ndarray:
    """Radius of the stenosis opening over theta, for each of the five opening classes."""
    theta = np.linspace(-np.pi, np.pi, N_THETA, endpoint=False)
    phi = rng.uniform(-np.pi, np.pi)
    rel = _wrap(theta - phi)
    if shape is OpeningShape.CIRCULAR:
        prof = np.ones_like(theta)
    elif shape in (OpeningShape.ELLIPTICAL, OpeningShape.SLIT_LIKE):
        a, b = (1.35, 0.72) if shape is OpeningShape.ELLIPTICAL else (2.1, 0.28)
        prof = a * b / np.sqrt((b * np.cos(rel)) ** 2 + (a * np.sin(rel)) ** 2)
    elif shape is OpeningShape.CRESCENT:
        # A rounded mass bulging in from one side (a disc at distance 0.9 of radius 0.8)
        # leaves a crescent of the opening, seen from the centreline.
        a, b = 0.9, 0.8
        sin, cos = np.abs(np.sin(rel)), np.cos(rel)
        hit = (cos > 0) & (a * sin < b)
        mass = a * cos - np.sqrt(np.maximum(b * b - (a * sin) ** 2, 0))
        prof = np.maximum(np.where(hit, np.minimum(mass, 1.5), 1.5), 0.08)
    elif shape is OpeningShape.IRREGULAR:
        prof = np.ones_like(theta)
        for k in range(2, 7):
            prof += rng.uniform(0.07, 0.2) * np.cos(k * theta + rng.uniform(-np.pi, np.pi))
        prof = np.maximum(prof, 0.35)
    else:
        raise ValueError(f"not an opening class: {shape}")
    return (mean_radius * prof).astype(np.float64)


_CONVEX = frozenset({OpeningShape.CIRCULAR, OpeningShape.ELLIPTICAL, OpeningShape.SLIT_LIKE})


def eccentric_profile(
    profile: np.ndarray, shape: OpeningShape, eccentricity_mm: float, direction: float
) -> tuple[np.ndarray, tuple[float, float]]:
    """The opening ``profile`` (radius over theta about its own centre) moved ``eccentricity_mm``
    off the lumen axis toward ``direction``, as a radius over theta about the axis.

    The axis stays inside the opening (a convex opening keeps 0.8 of its depth behind it, the
    others 0.5 of their narrowest radius), so the opening is star-shaped about it."""
    theta = np.linspace(-np.pi, np.pi, N_THETA, endpoint=False)
    behind = profile[np.argmin(np.abs(_wrap(theta - direction - np.pi)))]
    e = min(eccentricity_mm, 0.8 * behind if shape in _CONVEX else 0.5 * float(profile.min()))
    cx, cy = e * np.cos(direction), e * np.sin(direction)
    fine = np.linspace(-np.pi, np.pi, 8 * N_THETA, endpoint=False)
    rad = np.interp(fine, theta, profile, period=2 * np.pi)
    bx, by = cx + rad * np.cos(fine), cy + rad * np.sin(fine)
    about_axis = np.interp(theta, np.arctan2(by, bx), np.hypot(bx, by), period=2 * np.pi)
    return about_axis, (float(cx), float(cy))


def draw_occluding_folds(op: OrganParams, before_mm: float, rng: np.random.Generator) -> list[OccludingFold]:
    """The organ's deep folds, between the entrance and ``before_mm`` (short of the stenosis)."""
    lo, hi = START_MM + BEND_KEEP_CLEAR_MM, before_mm - BEND_KEEP_CLEAR_MM
    count = int(rng.integers(op.occluding_folds[0], op.occluding_folds[1] + 1))
    return [
        OccludingFold(
            float(rng.uniform(lo, hi)),
            float(rng.uniform(-np.pi, np.pi)),
            float(rng.uniform(*op.occluding_fold_depth)),
            float(rng.uniform(*FOLD_WIDTH_MM)),
        )
        for _ in range(count if hi > lo else 0)
    ]


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cells: tuple[int, int]) -> np.ndarray:
    """Smooth value noise in [-1, 1], periodic along the second axis."""
    coarse = rng.uniform(-1, 1, size=(cells[0] + 3, cells[1])).astype(np.float32)
    coarse = np.concatenate([coarse[:, -2:], coarse, coarse[:, :2]], axis=1)
    scale_x = shape[1] / cells[1]
    big = cv2.resize(
        coarse,
        (int(round(coarse.shape[1] * scale_x)), shape[0] + int(3 * shape[0] / cells[0])),
        interpolation=cv2.INTER_CUBIC,
    )
    pad = int(round(2 * scale_x))
    return big[: shape[0], pad : pad + shape[1]]


def draw_bends(op: OrganParams, stenosis_s: float, stenosis_length: float, rng: np.random.Generator) -> list[Bend]:
    """The organ's bends, drawn from its ranges; none overlaps the start, the stenosis or
    another bend (overlapping bends would add up to one compound turn beyond the ranges), and
    none is so short that the lumen folds over itself (:func:`shortest_bend_mm`)."""
    bends = []
    keep_out = [_around(stenosis_s, stenosis_length / 2 + BEND_KEEP_CLEAR_MM)]
    for _ in range(int(rng.integers(op.bends[0], op.bends[1] + 1))):
        angle = float(rng.uniform(*op.bend_angle_deg))
        length = max(float(rng.uniform(*op.bend_length_mm)), shortest_bend_mm(angle, op.radius_mm))
        half = length / 2
        lo, hi = half + START_MM + BEND_KEEP_CLEAR_MM, op.length_mm - half - 20.0
        for _ in range(20):  # rejection: a centre whose span clears the keep-out zones
            centre = float(rng.uniform(lo, hi)) if hi > lo else lo
            span = (centre - half, centre + half)
            if all(span[1] <= a or span[0] >= b for a, b in keep_out):
                break
        else:
            continue
        keep_out.append(_around(centre, half + BEND_GAP_MM))
        bends.append(Bend(centre, length, angle, float(rng.uniform(-np.pi, np.pi))))
    return bends


def shortest_bend_mm(angle_deg: float, radius_mm: float) -> float:
    """The shortest arc over which a bend of ``angle_deg`` keeps the centreline's tightest radius
    of curvature at least the lumen's radius (tighter, the inner wall would fold over itself): the
    raised-cosine curvature peaks at twice its mean, angle / length."""
    return 2.0 * np.deg2rad(angle_deg) * radius_mm


def _around(centre: float, half: float) -> tuple[float, float]:
    return centre - half, centre + half


def _centreline(op: OrganParams, bends: list[Bend], rng: np.random.Generator):
    """Centreline samples every DS_MM: gentle background curvature plus the bends, with a
    parallel-transported frame."""
    n = int(op.length_mm / DS_MM) + 1
    s = np.arange(n) * DS_MM
    kappa = np.deg2rad(op.curvature_deg_per_100mm) / 100.0  # rad per mm
    yaw_rate = np.zeros(n)
    pitch_rate = np.zeros(n)
    for wavelength in (op.length_mm / 1.3, op.length_mm / 2.7):
        yaw_rate += kappa * np.sin(2 * np.pi * s / wavelength + rng.uniform(0, 2 * np.pi))
        pitch_rate += kappa * np.sin(2 * np.pi * s / wavelength + rng.uniform(0, 2 * np.pi))
    for bend in bends:  # a raised-cosine curvature bump integrating to the bend's angle
        x = np.clip((s - bend.s_mm) / bend.length_mm, -0.5, 0.5)
        bump = np.where(np.abs(s - bend.s_mm) < bend.length_mm / 2, 1 + np.cos(2 * np.pi * x), 0.0) / bend.length_mm
        rate = np.deg2rad(bend.angle_deg) * bump
        yaw_rate += rate * np.cos(bend.direction)
        pitch_rate += rate * np.sin(bend.direction)
    tangent, normal = np.empty((n, 3)), np.empty((n, 3))
    t, nrm = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
    for i in range(n):  # turn the tangent in its own frame; parallel transport: the frame twists as little as possible
        tangent[i], normal[i] = t, nrm
        t = t + DS_MM * (yaw_rate[i] * nrm - pitch_rate[i] * np.cross(t, nrm))
        t /= np.linalg.norm(t)
        nrm = nrm - (nrm @ t) * t
        nrm /= np.linalg.norm(nrm)
    centre = np.concatenate([np.zeros((1, 3)), np.cumsum(tangent[:-1] * DS_MM, axis=0)])
    binormal = np.cross(tangent, normal)
    return s, centre, tangent, normal, binormal


def build_anatomy(
    organ: Organ, shape: OpeningShape, n_polyps: int, n_ulcers: int, params: PhantomParams, rng: np.random.Generator
) -> Anatomy:
    """A random phantom of one organ with the given opening shape and lesion counts."""
    op: OrganParams = getattr(params, organ.value)
    r0 = op.radius_mm
    st_s = STENOSIS_AT * op.length_mm
    bends = tuple(draw_bends(op, st_s, params.stenosis_length_mm, rng))
    s, centre, tangent, normal, binormal = _centreline(op, list(bends), rng)
    theta = np.linspace(-np.pi, np.pi, N_THETA, endpoint=False)
    S, TH = np.meshgrid(s, theta, indexing="ij")

    radius = r0 * (1 + 0.06 * _smooth_noise(rng, S.shape, (max(2, int(op.length_mm / 40)), 6)))
    if op.fold_depth > 0 and op.fold_period_mm > 0:
        phase = rng.uniform(0, 2 * np.pi)
        ridge = np.maximum(0.0, np.cos(2 * np.pi * S / op.fold_period_mm + phase)) ** 10
        taenia = 0.55 + 0.45 * (0.5 + 0.5 * np.cos(3 * TH + rng.uniform(0, 2 * np.pi)))
        radius *= 1 - op.fold_depth * ridge * taenia
    else:  # longitudinal mucosal folds of the esophagus
        radius *= 1 + 0.035 * np.cos(7 * TH + rng.uniform(0, 2 * np.pi))
    folds = tuple(draw_occluding_folds(op, st_s - params.stenosis_length_mm, rng))
    for fold in folds:  # a semilunar shelf over half the circumference
        ridge = np.exp(-0.5 * ((S - fold.s_mm) / fold.width_mm) ** 2)
        radius *= 1 - fold.depth * ridge * np.maximum(0.0, np.cos(_wrap(TH - fold.theta))) ** 0.7

    eccentricity = float(rng.uniform(*params.stenosis_eccentricity)) * r0
    profile = opening_profile(shape, params.stenosis_radius_fraction * r0, rng)
    throat, offset = eccentric_profile(profile, shape, eccentricity, float(rng.uniform(-np.pi, np.pi)))
    stenosis = Stenosis(st_s, params.stenosis_length_mm, shape, np.minimum(throat, MAX_THROAT_FRACTION * r0), offset)
    ramp = SHOULDER_FRACTION * params.stenosis_length_mm
    x = np.clip((np.abs(s - st_s) - params.stenosis_length_mm / 2) / ramp, 0, 1)
    blend = (1 - x * x * (3 - 2 * x))[:, None]  # 1 inside the stenosis, smooth shoulders
    radius = (1 - blend) * radius + blend * stenosis.throat_radius_mm[None, :]

    polyps = []
    for i in range(n_polyps):
        s_p = rng.uniform(0.22, 0.5) if i == 0 else rng.uniform(0.3, 0.52)
        theta_p, radius_p = rng.uniform(-np.pi, np.pi), rng.uniform(*params.polyp_radius_mm)
        height_p = min(rng.uniform(*params.polyp_height_mm), 0.9 * radius_p)  # domes, not spikes
        polyps.append(Polyp(s_p * op.length_mm, theta_p, radius_p, height_p))
    polyps = tuple(polyps)
    for p in polyps:
        d = np.hypot(S - p.s_mm, r0 * _wrap(TH - p.theta)) / p.radius_mm
        radius -= np.where(d < 1, p.height_mm * np.clip(1 - d * d, 0, 1) ** 0.6, 0.0)  # a sessile dome
    ulcers = tuple(
        Ulcer(
            rng.uniform(0.25, 0.5) * op.length_mm,
            rng.uniform(-np.pi, np.pi),
            rng.uniform(*params.ulcer_radius_mm),
            rng.uniform(*params.ulcer_radius_mm) * 0.8,
        )
        for _ in range(n_ulcers)
    )
    for u in ulcers:
        d2 = ((S - u.s_mm) / u.radius_s_mm) ** 2 + (r0 * _wrap(TH - u.theta) / u.radius_theta_mm) ** 2
        radius += np.where(d2 < 1, u.depth_mm * (1 - d2), 0.0)

    radius = np.maximum(radius, 0.6)
    radius_ds = np.gradient(radius, DS_MM, axis=0)
    radius_dtheta = (np.roll(radius, -1, axis=1) - np.roll(radius, 1, axis=1)) / (2 * 2 * np.pi / N_THETA)
    albedo = _albedo(organ, op.length_mm, r0, polyps, ulcers, stenosis, rng)
    return Anatomy(
        organ,
        r0,
        op.length_mm,
        centre,
        tangent,
        normal,
        binormal,
        radius,
        radius_ds,
        radius_dtheta,
        albedo,
        polyps,
        ulcers,
        stenosis,
        bends,
        folds,
    )


_BASE_COLOUR = {Organ.ESOPHAGUS: (0.86, 0.62, 0.58), Organ.COLON: (0.90, 0.56, 0.44)}


def _albedo(
    organ: Organ,
    length: float,
    r0: float,
    polyps: tuple[Polyp, ...],
    ulcers: tuple[Ulcer, ...],
    stenosis: Stenosis,
    rng: np.random.Generator,
) -> np.ndarray:
    """Mucosa albedo on the (s, theta) texture grid: noise, vessels, lesions."""
    n_s = int(length / TEX_DS_MM) + 1
    shape = (n_s, TEX_N_THETA)
    tex = np.empty(shape + (3,), np.float32)
    tex[:] = _BASE_COLOUR[organ]
    fine = _smooth_noise(rng, shape, (n_s // 8, TEX_N_THETA // 8))
    coarse = _smooth_noise(rng, shape, (max(2, n_s // 60), 12))
    tex *= (1 + 0.07 * fine + 0.08 * coarse)[..., None]
    tex[..., 1] *= 1 + 0.05 * coarse

    vessels = np.zeros(shape, np.uint8)
    px_per_mm_theta = TEX_N_THETA / (2 * np.pi * r0)
    for _ in range(int(length / 6)):
        pts = [np.array([rng.uniform(0, TEX_N_THETA), rng.uniform(0, n_s)])]
        heading = rng.uniform(0, 2 * np.pi)
        for _ in range(rng.integers(6, 18)):
            heading += rng.normal(0, 0.5)
            step_mm = rng.uniform(1.0, 2.5)
            pts.append(pts[-1] + step_mm * np.array([np.cos(heading) * px_per_mm_theta, np.sin(heading) / TEX_DS_MM]))
        poly = np.rint(np.array(pts)).astype(np.int32)
        for shift in (-TEX_N_THETA, 0, TEX_N_THETA):  # draw across the theta seam
            cv2.polylines(
                vessels,
                [poly + np.array([shift, 0], np.int32)],
                False,
                int(rng.integers(90, 255)),
                thickness=int(rng.integers(1, 3)),
                lineType=cv2.LINE_AA,
            )
    v = cv2.GaussianBlur(vessels, (3, 3), 0).astype(np.float32)[..., None] / 255.0
    tex = tex * (1 - 0.45 * v) + np.array([0.55, 0.18, 0.25], np.float32) * 0.45 * v

    s = (np.arange(n_s) * TEX_DS_MM)[:, None]
    th = np.linspace(-np.pi, np.pi, TEX_N_THETA, endpoint=False)[None, :]
    fibrotic = np.exp(-(((s - stenosis.s_mm) / (stenosis.length_mm * 0.7)) ** 2))[..., None]
    tex = tex * (1 - 0.35 * fibrotic) + np.array([0.93, 0.80, 0.76], np.float32) * 0.35 * fibrotic
    for p in polyps:
        d = np.hypot(s - p.s_mm, r0 * _wrap(th - p.theta)) / p.radius_mm
        w = np.clip(1.3 - d, 0, 1)[..., None] ** 0.7
        tex = tex * (1 - w) + np.array([0.92, 0.42, 0.36], np.float32) * (1 + 0.1 * fine[..., None]) * w
    for u in ulcers:
        d = np.sqrt(((s - u.s_mm) / u.radius_s_mm) ** 2 + (r0 * _wrap(th - u.theta) / u.radius_theta_mm) ** 2)
        rim = np.exp(-(((d - 1.0) / 0.25) ** 2))[..., None]
        base = (d < 0.92)[..., None]
        tex = tex * (1 - 0.6 * rim) + np.array([0.78, 0.22, 0.2], np.float32) * 0.6 * rim
        tex = np.where(base, np.array([0.95, 0.9, 0.68], np.float32) * (1 + 0.08 * fine[..., None]), tex)
    return np.clip(tex, 0, 1).astype(np.float32)
