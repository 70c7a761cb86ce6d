"""Zero-shot domain shifts of the simulated scene (the paper's Table III).

Each shift is a change of the phantom's parameters (``zero_shot`` in params.yaml), so the
simulator renders the shifted scene and derives its ground truth from the same geometry:

- view: the camera's field of view and a more bent entrance pose (``phantom.fov_deg``,
  ``phantom.tip.entrance_bend_deg``);
- reflection: stronger, broader highlights and a wet film flowing along the wall whose glints
  move from frame to frame (the pixels only);
- deformation: a peristaltic wave and an ovalising cross-section over time; the rasterised
  wall, its depth and the tip's clearances are the moved wall's;
- texture: the mucosa's colour and an unseen texture family (a cellular crypt pattern).
"""

from __future__ import annotations

import cv2
import numpy as np

from pipeline.config import DeformationShift, Params, ReflectionShift, TextureShift
from schemas.vocab import DomainShift

FILM_SPECK_FRACTION = 0.012  # share of the film's texels that glint
CRYPT_CELL_TEXELS = 14.0  # the crypt pattern's cell size on the texture grid


def shifted_params(params: Params, shift: DomainShift) -> Params:
    """``params`` with the phantom shifted as ``zero_shot`` says for ``shift``."""
    zero_shot, phantom = params.zero_shot, params.phantom
    if shift is DomainShift.VIEW:
        tip = phantom.tip.model_copy(update={"entrance_bend_deg": zero_shot.view.entrance_bend_deg})
        phantom = phantom.model_copy(update={"fov_deg": zero_shot.view.fov_deg, "tip": tip})
    else:
        phantom = phantom.model_copy(update={"shift": getattr(zero_shot, shift.value)})
    return params.model_copy(update={"phantom": phantom})


def shifted_albedo(albedo: np.ndarray, shift: TextureShift, seed: int) -> np.ndarray:
    """The albedo texture (n, TEX_N_THETA, 3, linear RGB in [0, 1]) with its hue rotated, its
    saturation scaled and the crypt pattern (seeded) blended in by ``shift.family``."""
    hsv = cv2.cvtColor(np.ascontiguousarray(albedo, np.float32), cv2.COLOR_RGB2HSV)
    hsv[..., 0] = np.mod(hsv[..., 0] + np.float32(shift.hue_deg), np.float32(360))
    hsv[..., 1] = np.clip(hsv[..., 1] * np.float32(shift.saturation), 0, 1)
    coloured = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    crypts = crypt_pattern(albedo.shape[:2], seed)
    gain = np.float32(1 - shift.family) + np.float32(shift.family) * (np.float32(0.45) + np.float32(0.75) * crypts)
    return np.clip(coloured * gain[..., None], 0, 1).astype(np.float32)


def crypt_pattern(shape: tuple[int, int], seed: int) -> np.ndarray:
    """A cellular pattern in [0, 1] (bright rims around dark pits, as magnified colonic crypts),
    periodic around the circumference (axis 1): the distance to seeded pit centres."""
    rows, cols = shape
    rng = np.random.default_rng([seed, 31])
    n = max(1, int(rows * cols / CRYPT_CELL_TEXELS**2))
    pits = np.full((rows, 3 * cols), 255, np.uint8)  # tiled three times around, so the middle wraps
    y, x = rng.integers(0, rows, n), rng.integers(0, cols, n)
    for offset in (0, cols, 2 * cols):
        pits[y, x + offset] = 0
    distance = cv2.distanceTransform(pits, cv2.DIST_L2, 5)[:, cols : 2 * cols]
    return np.clip(distance / np.float32(CRYPT_CELL_TEXELS * 0.6), 0, 1).astype(np.float32)


def wet_film(shape: tuple[int, int], seed: int) -> np.ndarray:
    """The wet film's glint strength per texel in [0, 1] (seeded sparse specks, slightly blurred)."""
    rng = np.random.default_rng([seed, 37])
    specks = (rng.random(shape, dtype=np.float32) < FILM_SPECK_FRACTION).astype(np.float32)
    film = cv2.GaussianBlur(specks, (0, 0), 1.2, borderType=cv2.BORDER_REFLECT)
    return np.clip(film / max(float(film.max()), 1e-6), 0, 1).astype(np.float32)


def specular(strength: float, shininess: float, shift: object) -> tuple[float, float]:
    """The specular strength and shininess of a phantom, the reflection shift's where it has one."""
    if isinstance(shift, ReflectionShift):
        return strength * shift.specular_gain, shift.specular_shininess
    return strength, shininess


def wall_motion(
    shift: DeformationShift, s_mm: np.ndarray, theta: np.ndarray, frame: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The moved wall's radius factor f(s, theta, t) at ``frame`` and its derivatives d f / d s and
    d f / d theta: a wave travelling along the lumen plus an ovalisation of the cross-section."""
    wave = 2 * np.pi * (frame / shift.period_frames - np.asarray(s_mm) / shift.wavelength_mm)
    oval = shift.fold_amplitude * np.sin(2 * np.pi * frame / shift.fold_period_frames)
    factor = 1 + shift.amplitude * np.sin(wave) + oval * np.cos(2 * np.asarray(theta))
    d_s = shift.amplitude * np.cos(wave) * (-2 * np.pi / shift.wavelength_mm)
    d_theta = -2 * oval * np.sin(2 * np.asarray(theta))
    return factor, np.broadcast_to(d_s, factor.shape), np.broadcast_to(d_theta, factor.shape)
