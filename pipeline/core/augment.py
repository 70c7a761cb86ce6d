"""Augmentation transforms (SPEC §3.15): one seeded transform per variant, for pixels and labels.

``AugmentTransform`` is a torchvision.transforms.v2-style transform whose random parameters
are already drawn (numpy / OpenCV). One 2x3 affine - flips about the image centre, then a
rotation about it, output the same size - moves images, masks, points and hulls alike;
brightness, contrast, saturation, RGB gains and blur touch images only. Coordinates are
continuous pixels: pixel (column i, row j) covers [i, i+1] x [j, j+1], the centre is
(W/2, H/2), x points right, y down, and a positive rotation turns the picture
counter-clockwise on screen (as OpenCV and torchvision do). Labels are never transformed
here: ``augmented_inputs`` moves an episode's hulls and teleop commands, and the labels
stage's rules re-derive every label from them.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import shapely
from numpy.typing import ArrayLike

from pipeline.config import AugmentParams
from pipeline.core.labelling import EpisodeInputs, episode_id
from pipeline.core.video import iter_video_frames
from pipeline.rules.action import motion_action, steering_offset
from pipeline.rules.motor_command import motor_command
from schemas.atomic import atomic_path
from schemas.augment import AugmentVariant
from schemas.errors import EndoCausalError
from schemas.records import Hull
from schemas.split import SplitAssignment
from schemas.tables import read_records
from schemas.vocab import MotionAction, Split

_GREY = np.array([0.299, 0.587, 0.114], np.float32)  # ITU-R 601 luma, as torchvision


@dataclasses.dataclass(frozen=True)
class AugmentTransform:
    """The drawn parameters of one variant; every method is a pure function of them.

    The defaults are the identity. ``schemas.augment.AugmentVariant`` stores the same
    fields (``record`` / ``from_record``), so a stored variant re-renders exactly.
    """

    variant: str
    seed: int
    width: int
    height: int
    hflip: bool = False
    vflip: bool = False
    rotation_deg: float = 0.0
    brightness: float = 1.0
    contrast: float = 1.0
    saturation: float = 1.0
    gain_r: float = 1.0
    gain_g: float = 1.0
    gain_b: float = 1.0
    blur_sigma: float = 0.0

    @classmethod
    def draw(cls, variant: str, seed: int, params: AugmentParams, width: int, height: int) -> AugmentTransform:
        """Draw a variant's parameters from ``params``' ranges with numpy's generator seeded by ``seed``."""
        rng = np.random.default_rng(seed)
        hflip = bool(rng.random() < params.hflip_probability)
        vflip = bool(rng.random() < params.vflip_probability)
        rotation = float(rng.uniform(-params.rotation_max_deg, params.rotation_max_deg))
        brightness, contrast, saturation = (
            float(rng.uniform(*r)) for r in (params.brightness, params.contrast, params.saturation)
        )
        gain_r, gain_g, gain_b = (float(g) for g in rng.uniform(1 - params.colour_gain, 1 + params.colour_gain, 3))
        return cls(
            variant=variant,
            seed=seed,
            width=width,
            height=height,
            hflip=hflip,
            vflip=vflip,
            rotation_deg=rotation,
            brightness=brightness,
            contrast=contrast,
            saturation=saturation,
            gain_r=gain_r,
            gain_g=gain_g,
            gain_b=gain_b,
            blur_sigma=float(rng.uniform(0, params.blur_sigma_max)),
        )

    @classmethod
    def from_record(cls, record: AugmentVariant) -> AugmentTransform:
        return cls(**record.model_dump(include={f.name for f in dataclasses.fields(cls)}))

    def record(self, recording_id: str, frames_path: str | None = None) -> AugmentVariant:
        return AugmentVariant(
            episode_id=episode_id(recording_id, self.variant),
            recording_id=recording_id,
            frames_path=frames_path,
            **dataclasses.asdict(self),
        )

    @functools.cached_property
    def matrix(self) -> np.ndarray:
        """The 2x3 affine on continuous pixel coordinates: the flips, then the rotation."""
        flip = np.array(
            [
                [-1.0 if self.hflip else 1.0, 0.0, float(self.width) if self.hflip else 0.0],
                [0.0, -1.0 if self.vflip else 1.0, float(self.height) if self.vflip else 0.0],
                [0.0, 0.0, 1.0],
            ]
        )
        rotate = cv2.getRotationMatrix2D((self.width / 2, self.height / 2), self.rotation_deg, 1.0)
        return rotate @ flip

    def points(self, xy: ArrayLike) -> np.ndarray:
        """(n, 2) points [x, y] carried by the affine (a flip alone is exact: x -> W - x)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return xy @ self.matrix[:, :2].T + self.matrix[:, 2]

    def image(self, rgb: np.ndarray) -> np.ndarray:
        """The variant of an RGB uint8 (H, W, 3) frame: photometry, then the affine (bilinear, black outside)."""
        out = rgb.astype(np.float32) * self.brightness
        out = self.contrast * out + (1 - self.contrast) * float((out @ _GREY).mean())
        out = self.saturation * out + (1 - self.saturation) * (out @ _GREY)[..., None]
        out *= np.array([self.gain_r, self.gain_g, self.gain_b], np.float32)
        if self.blur_sigma > 0:
            out = cv2.GaussianBlur(out, (0, 0), self.blur_sigma)
        return self._warp(np.clip(np.rint(out), 0, 255).astype(np.uint8), cv2.INTER_LINEAR)

    def mask(self, mask: np.ndarray) -> np.ndarray:
        """A (H, W) bool or integer (up to int32) mask carried by the affine: nearest neighbour, 0 outside."""
        if mask.dtype == bool:
            return self._warp(mask.astype(np.uint8), cv2.INTER_NEAREST).astype(bool)
        return self._warp(mask, cv2.INTER_NEAREST)

    def _warp(self, array: np.ndarray, interpolation: int) -> np.ndarray:
        if array.shape[:2] != (self.height, self.width):
            raise ValueError(
                f"{self.variant}: array is {array.shape[:2]}, the transform is for {self.height, self.width}"
            )
        linear, shift = self.matrix[:, :2], self.matrix[:, 2]
        on_pixel_centres = np.column_stack([linear, shift + 0.5 * linear.sum(axis=1) - 0.5])
        return cv2.warpAffine(
            array, on_pixel_centres, (self.width, self.height), flags=interpolation, borderMode=cv2.BORDER_CONSTANT
        )

    def hulls(self, hulls: Sequence[Hull]) -> list[Hull]:
        """Every hull carried by the affine and clipped to the frame, in input order.

        A hull that stays inside the frame keeps its transformed centroid and its area (the
        affine preserves both), so flips are exact; a clipped hull gets the ring, centroid,
        area and box of the clipped polygon; a hull clipped to nothing is dropped.
        """
        if not hulls:
            return []
        counts = [len(h.hull) for h in hulls]
        coords = self.points([point for h in hulls for point in h.hull])
        polygons = shapely.polygons(shapely.linearrings(coords, indices=np.repeat(np.arange(len(hulls)), counts)))
        frame = shapely.box(0, 0, self.width, self.height)
        inside = shapely.covered_by(polygons, frame)
        shapes = np.where(inside, polygons, shapely.intersection(polygons, frame))
        keep = (shapely.get_type_id(shapes) == shapely.GeometryType.POLYGON) & (shapely.area(shapes) > 0)
        shapes = shapely.orient_polygons(shapes[keep], exterior_cw=False)
        kept = [h for h, k in zip(hulls, keep) if k]
        inside = inside[keep]
        area = np.where(inside, [h.area for h in kept], shapely.area(shapes))
        moved = self.points([[h.centroid_x, h.centroid_y] for h in kept])
        centroid = np.where(inside[:, None], moved, shapely.get_coordinates(shapely.centroid(shapes)))
        return [
            Hull.model_validate(
                {
                    **h.model_dump(),
                    "hull": shapely.get_coordinates(shapely.get_exterior_ring(shape))[:-1].tolist(),
                    "centroid_x": cx,
                    "centroid_y": cy,
                    "area": a,
                    "bbox": [x0, y0, x1 - x0, y1 - y0],
                }
            )
            for h, shape, a, (cx, cy), (x0, y0, x1, y1) in zip(
                kept, shapes, area.tolist(), centroid.tolist(), shapely.bounds(shapes).tolist()
            )
        ]

    def action(self, action: MotionAction, tau_a: float) -> MotionAction:
        """A logged teleop command as the variant sees it: the offset it answers
        (:func:`~pipeline.rules.action.steering_offset`) carried by the affine and labelled by the
        action rule with ``tau_a`` (SPEC §3.7); forward, backward and stop unchanged."""
        offset = steering_offset(MotionAction(action), tau_a)
        if offset is None:
            return MotionAction(action)
        dx, dy = (self.matrix[:, :2] @ np.array(offset)).tolist()
        return motion_action(dx, dy, tau_a)


def augmented_inputs(inputs: EpisodeInputs, transform: AugmentTransform, tau_a: float) -> EpisodeInputs:
    """An episode's inputs as the variant sees them: hulls and teleop commands transformed
    (the commands' directions re-labelled by the action rule with ``tau_a``).

    Events and the annotated opening shape stay: flips and rotations keep the opening's class.
    """
    meta = inputs.metadata
    if (meta.width, meta.height) != (transform.width, transform.height):
        raise ValueError(f"{meta.recording_id}: frames are {meta.width}x{meta.height}, {transform.variant} is not")
    moved = {a: transform.action(a, tau_a) for a in MotionAction}
    updates = {
        a: {"action": b, **{f"motor_{k}": v for k, v in motor_command(b)._asdict().items()}} for a, b in moved.items()
    }
    commands = [c.model_copy(update=updates[c.action]) for c in inputs.commands]
    return dataclasses.replace(inputs, hulls=transform.hulls(inputs.hulls), commands=commands)


def variant_id(index: int) -> str:
    return f"aug-{index}"


def variant_seed(seed: int, recording_id: str, index: int) -> int:
    """A 63-bit seed for one variant from the stage seed, the recording and the variant index."""
    digest = hashlib.sha256(f"{seed}/{recording_id}/{index}".encode()).digest()
    return int.from_bytes(digest[:8], "big") >> 1


def train_recordings(assignments: Path) -> list[str]:
    """The recordings the split assigns to train, sorted."""
    return sorted(a.recording_id for a in read_records(assignments, SplitAssignment) if a.split is Split.TRAIN)


def write_frames(video: Path, transform: AugmentTransform, frames: Sequence[int], path: Path) -> None:
    """Render ``frames`` (increasing 0-based indices) of ``video`` into one .npy, uint8 (n, H, W, 3), streamed."""
    slot = {frame: i for i, frame in enumerate(frames)}
    with atomic_path(path) as tmp:
        out = np.lib.format.open_memmap(
            tmp, mode="w+", dtype=np.uint8, shape=(len(frames), transform.height, transform.width, 3)
        )
        written = 0
        for index, rgb in enumerate(itertools.islice(iter_video_frames(video), frames[-1] + 1 if frames else 0)):
            if index in slot:
                out[slot[index]] = transform.image(rgb)
                written += 1
        if written < len(frames):
            raise AugmentError(f"{video}: the video ends before frame {frames[written]}")
        out.flush()
        del out


class AugmentError(EndoCausalError, ValueError):
    """The stage's inputs disagree (e.g. a training recording that was never ingested)."""
