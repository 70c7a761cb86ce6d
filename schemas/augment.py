"""Records of the augmentation stage (SPEC §3.15): the drawn parameters of every variant.

A row holds everything ``pipeline.core.augment.AugmentTransform`` needs, so a variant's pixels,
masks and hulls are re-rendered exactly from it, on disk or on the fly in the loader.
"""

from __future__ import annotations

from typing import Annotated, ClassVar

from pydantic import Field, FiniteFloat

from schemas.records import Identifier, NonEmpty, PositiveInt, Record

Factor = Annotated[FiniteFloat, Field(gt=0, description="1 leaves the image unchanged")]


class AugmentVariant(Record):
    """One augmented variant of a training recording and the transform that makes it.

    Geometry: flips about the image centre, then a rotation about it, counter-clockwise
    on screen for positive ``rotation_deg`` (x right, y down), output the same size.
    Photometry, on the image only: brightness, contrast, saturation, RGB gains, blur.
    """

    SCHEMA_NAME: ClassVar[str] = "AugmentVariant"
    SORT_KEY: ClassVar[tuple[str, ...]] = ("episode_id",)

    episode_id: Identifier
    recording_id: Identifier
    variant: Identifier = Field(description="aug-1, aug-2, ...")
    seed: Annotated[int, Field(ge=0, description="the seed the parameters were drawn from")]
    width: PositiveInt = Field(description="frame width the transform is for, px")
    height: PositiveInt = Field(description="frame height the transform is for, px")
    hflip: bool
    vflip: bool
    rotation_deg: Annotated[FiniteFloat, Field(ge=-180, le=180)]
    brightness: Factor
    contrast: Factor
    saturation: Factor
    gain_r: Factor
    gain_g: Factor
    gain_b: Factor
    blur_sigma: Annotated[FiniteFloat, Field(ge=0, description="Gaussian sigma px; 0 is no blur")]
    frames_path: NonEmpty | None = Field(
        None, description="rendered stride frames (.npy, uint8 n x H x W x 3) relative to the stage's folder"
    )
