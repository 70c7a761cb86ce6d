"""Typed view of params.yaml: every number a stage uses, validated once at load time.

The dataset stages' sections are defined here; ``train:`` is :mod:`training.config`'s and
``runtime:`` is :mod:`pipeline.runtime.config`'s. Every code default equals params.yaml's
value (tests/test_config_defaults.py).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import AfterValidator, BaseModel, Field, ValidationError

from pipeline.config_base import Section
from pipeline.rules.geometry import GeometryParams
from pipeline.runtime.config import RuntimeParams
from schemas.errors import EndoCausalError
from schemas.vocab import DomainShift, InstanceClass, ProposerBackend, Split
from training.config import TrainParams


class ExecutorParams(Section):
    """How every per-episode stage runs (pipeline/core/executor.py); results never depend on it."""

    backend: Literal["local", "ray"] = Field("local", description="local: a process pool here; ray: Ray tasks")
    workers: int = Field(
        2, ge=1, description="episodes at once: local processes, or Ray tasks (and a Ray instance's CPUs)"
    )
    ray_address: str | None = Field(
        None,
        pattern=r"^(auto|(ray://)?[\w.-]+:\d{1,5})$",
        description="None: start a local Ray instance with `workers` CPUs; auto, host:port or ray://host:port: join",
    )
    ray_num_cpus_per_task: float = Field(1.0, gt=0, description="CPUs Ray reserves for each episode task")


class SampleParams(Section):
    recordings: int = Field(6, ge=1)
    max_frames: int = Field(720, ge=40, description="longer episodes are cut and terminated incomplete")
    width: int = Field(320, ge=64)
    height: int = Field(256, ge=64)
    fps: int = Field(20, ge=1)
    incomplete_fraction: float = Field(0.25, ge=0, le=1)
    recovery_probability: float = Field(0.75, ge=0, le=1)
    inspect_probability: float = Field(0.8, ge=0, le=1)
    distal_confirmation_probability: float = Field(0.75, ge=0, le=1)


def _ordered(value: tuple) -> tuple:
    if value[0] > value[1]:
        raise ValueError(f"range {list(value)}: low is above high")
    return value


Range = Annotated[tuple[float, float], AfterValidator(_ordered)]  # [low, high]: drawn uniformly
IntRange = Annotated[
    tuple[int, int], AfterValidator(_ordered)
]  # [low, high]: an integer drawn uniformly, both included


class OrganParams(Section):
    """One organ's phantom anatomy (pipeline/phantom/anatomy.py); ranges are drawn per phantom."""

    radius_mm: float = Field(gt=0)
    length_mm: float = Field(gt=0)
    curvature_deg_per_100mm: float = Field(ge=0, description="gentle background curvature everywhere")
    bends: IntRange = Field(description="flexures per phantom (colon) or curves (esophagus), uniform")
    bend_angle_deg: Range = Field(description="total turn of one bend")
    bend_length_mm: Range = Field(description="arc length over which a bend turns")
    fold_depth: float = Field(ge=0, lt=1, description="haustral fold depth as a fraction of the radius")
    fold_period_mm: float = Field(ge=0)
    occluding_folds: IntRange = Field(description="deep semilunar folds per phantom that hide part of the lumen")
    occluding_fold_depth: Range = Field(description="their depth, a fraction of the radius")


class TipParams(Section):
    """The simulated endoscope tip (pipeline/phantom/camera.py, simulator.py): its entrance pose and motion."""

    entrance_bend_deg: float = Field(20.0, ge=0, lt=90, description="entrance yaw and pitch, uniform in +-this")
    entrance_roll_deg: float = Field(180.0, ge=0, le=180, description="roll of the view, uniform in +-this")
    drift_deg_per_mm: Range = Field((0.1, 0.3), description="heading drift of the advancing tip, rate per stretch")
    drift_stretch_mm: Range = Field(
        (10.0, 35.0), description="the drift's rate and direction hold this far, then change"
    )
    drift_walk_deg: float = Field(
        3.0, ge=0, description="the heading's random walk while advancing: sd per square root of a mm"
    )
    roll_drift_deg_per_mm: Range = Field(
        (1.5, 4.0), description="the view's roll as the shaft pushed in twists: rate per stretch, either sign"
    )
    roll_drift_stretch_mm: Range = Field(
        (10.0, 30.0), description="the roll drift's rate and sign hold for this much shaft pushed in, then change"
    )
    roll_walk_deg: float = Field(
        4.0, ge=0, description="the roll's random walk while the shaft is pushed in: sd per square root of a mm"
    )
    free_angle_deg: float = Field(25.0, ge=0, lt=90, description="the way ahead this far off the axis: full advance")
    stall_angle_deg: float = Field(50.0, gt=0, lt=90, description="the way ahead this far off the axis: no advance")
    lookahead_radii: float = Field(2.0, gt=0, description="the way ahead: the centreline this many radii on")


class ViewShift(Section):
    """Zero-shot view shift: another lens (field of view) and a more bent entrance pose."""

    fov_deg: float = Field(85.0, gt=10, lt=170, description="the shifted camera's horizontal field of view")
    entrance_bend_deg: float = Field(35.0, ge=0, lt=90, description="entrance yaw and pitch, uniform in +-this")


class ReflectionShift(Section):
    """Zero-shot reflection shift: stronger, broader specular highlights and a moving wet film that glints."""

    specular_gain: float = Field(2.5, ge=0, description="times phantom.specular_strength")
    specular_shininess: float = Field(14.0, gt=0, description="replaces phantom.specular_shininess (lower: broader)")
    glare: float = Field(0.8, ge=0, description="strength of the wet film's glints")
    glare_speed_mm_per_frame: float = Field(0.6, ge=0, description="how fast the film flows along the wall")


class DeformationShift(Section):
    """Zero-shot deformation: the wall moves (a peristaltic wave) and the folds deform (the
    cross-section ovalises), over time; the ground truth is the moved wall's."""

    amplitude: float = Field(0.14, ge=0, lt=0.5, description="the wave's radius change, a fraction of the radius")
    period_frames: float = Field(32.0, gt=0, description="the wave's period (frames: 1.6 s at 20 fps)")
    wavelength_mm: float = Field(50.0, gt=0, description="the wave's length along the lumen")
    fold_amplitude: float = Field(0.1, ge=0, lt=0.5, description="the cross-section's ovalisation, a fraction")
    fold_period_frames: float = Field(46.0, gt=0, description="the ovalisation's period (frames)")


class TextureShift(Section):
    """Zero-shot texture shift: the mucosa's colour and a texture family the training phantoms never had."""

    hue_deg: float = Field(20.0, ge=-180, le=180, description="the mucosa's hue rotated by this")
    saturation: float = Field(1.35, ge=0, description="its saturation scaled by this")
    family: float = Field(0.7, ge=0, le=1, description="weight of the unseen family (a cellular crypt pattern)")


class PhantomParams(Section):
    fov_deg: float = Field(110.0, gt=10, lt=170)
    esophagus: OrganParams
    colon: OrganParams
    stenosis_radius_fraction: float = Field(0.32, gt=0.05, lt=0.9)
    stenosis_length_mm: float = Field(18.0, gt=0)
    stenosis_eccentricity: Range = Field(
        (0.0, 0.45), description="the opening's centre off the lumen axis, a fraction of the normal radius"
    )
    polyp_radius_mm: tuple[float, float] = (2.2, 4.0)
    polyp_height_mm: tuple[float, float] = (2.0, 4.5)
    ulcer_radius_mm: tuple[float, float] = (2.5, 4.5)
    max_polyps: int = Field(2, ge=0, le=2)
    max_ulcers: int = Field(1, ge=0, le=1)
    light_falloff_eps_mm: float = Field(2.0, gt=0)
    specular_shininess: float = Field(40.0, gt=0)
    specular_strength: float = Field(0.55, ge=0)
    vignetting: float = Field(0.45, ge=0, le=1)
    noise_sigma: float = Field(0.012, ge=0)
    tip: TipParams = TipParams()
    shift: ReflectionShift | DeformationShift | TextureShift | None = Field(
        None,
        description="a zero-shot domain shift of the appearance or motion (the zero_shot stage's; the sample has none)",
    )


class MotorParams(Section):
    yaw_deg_per_frame: float = Field(0.9, gt=0)
    pitch_deg_per_frame: float = Field(0.9, gt=0)
    axial_mm_per_frame: float = Field(0.55, gt=0)
    bend_length_mm: float = Field(14.0, ge=0)
    max_bend_deg: float = Field(55.0, gt=0, lt=90)


class TeleopParams(Section):
    """The scripted teleoperator of the sample (pipeline/phantom/teleop.py); ranges are drawn per episode."""

    hold_frames: int = Field(4, ge=1, description="the operator re-decides every this many frames")
    deadband: Range = Field(
        (0.25, 0.6), description="the operator's centring tolerance, a fraction of the image's half-width"
    )
    stenosis_deadband_factor: float = Field(
        0.6, gt=0, le=1, description="aligning with and traversing the stenosis, the operator centres this much tighter"
    )
    reaction_delay_decisions: IntRange = Field((0, 2), description="decisions act on a view this old")
    overshoot_probability: float = Field(0.35, ge=0, le=1, description="a correction held too long")
    overshoot_decisions: IntRange = Field((1, 3), description="how many decisions too long")
    hand_noise_probability: float = Field(0.08, ge=0, le=1, description="per decision: a spurious steering command")
    lapse_probability: float = Field(0.05, ge=0, le=1, description="per decision: attention lapses (forward only)")
    lapse_decisions: IntRange = Field((3, 8), description="how long a lapse lasts")
    single_axis_probability: float = Field(
        0.8, ge=0, le=1, description="per episode: the operator turns one wheel at a time (the larger offset first)"
    )
    confirm_distance_mm: float = Field(70.0, gt=0)
    prepare_distance_mm: float = Field(30.0, gt=0)
    usable_view_frames: tuple[int, int] = (8, 20)
    settle_frames: int = Field(24, ge=1)
    stop_frames: int = Field(8, ge=1)
    wall_clearance_mm: float = Field(1.2, ge=0)


class IngestParams(Section):
    fps: int = Field(20, ge=1, description="the frame rate every recording must have")


class LabelParams(Section):
    tau_a: float = Field(40, gt=0, description="px, motion-action threshold (SPEC 3.7)")
    stride: int = Field(4, ge=1, description="decision stride in frames")
    write_margin: float = Field(0.25, ge=0, description="memory write: area exceeds the best so far by this fraction")
    polyp_margin_px: float = Field(24, ge=0, description="a polyp this near the path gives avoid_polyp_contact")
    centre_fraction: float = Field(0.15, gt=0, lt=0.5, description="spatial words: half-width of the centre band")
    offset_quantum_px: int = Field(
        20, ge=1, description="the reasoning's target offset is rounded to a multiple of this (1: exact pixels)"
    )
    min_visible_px: float = Field(
        100, gt=0, description="a lesion is present where its hull covers this many px at a decision (SPEC 3.13)"
    )
    geometry: GeometryParams = GeometryParams()


class Sam3Params(Section):
    checkpoint: str = Field("models/sam3", description="local checkpoint directory (from_pretrained)")
    model_id: str = Field("facebook/sam3", description="what the checkpoint is, for provenance")
    score_threshold: float = Field(0.5, ge=0, le=1)
    mask_threshold: float = Field(0.5, ge=0, le=1)
    chunk_frames: int = Field(64, ge=1, description="frames per video session: bounds memory")
    device: str = Field("auto", pattern="^(auto|cpu|cuda(:[0-9]+)?)$")


class ClassicalParams(Section):
    """The embedded OpenCV proposer's parameters (pipeline/proposers/classical.py).

    Lengths are pixels of the working image (``work_width`` wide); areas are fractions of
    the frame; luminance levels are fractions of the frame's mean luminance; chroma
    contrasts are differences of log(R/G) or log(G/B) from the local background.
    """

    work_width: int = Field(160, ge=32, description="frames are analysed resized to this width")
    luma_sigma_px: float = Field(0.5, gt=0, description="Gaussian blur of the luminance image")
    lumen_level: float = Field(0.35, gt=0, lt=1, description="far lumen: luma below this level")
    lumen_close_px: int = Field(7, ge=1, description="closing kernel that seals the dark ring before hole filling")
    lumen_min_area: float = Field(0.015, gt=0, lt=1, description="a smaller far region is a narrowed opening")
    lumen_ring_ratio: float = Field(4.0, gt=1, description="a lumen holding an opening covers this many times its area")
    stenosis_level: float = Field(0.2, gt=0, lt=1, description="opening inside the lumen: luma below this level")
    stenosis_rim_px: int = Field(3, ge=1, description="width of the rim around an opening")
    stenosis_rim_contrast: float = Field(1.2, gt=1, description="an opening's rim is this many times brighter than it")
    stenosis_min_solidity: float = Field(0.7, gt=0, le=1, description="area over convex hull area of an opening")
    chroma_sigma_px: float = Field(1.0, gt=0, description="Gaussian blur of the chroma images")
    chroma_floor: float = Field(4.0, gt=0, description="added to RGB (0-255) before the log: finite chroma in the dark")
    background_sigma_px: float = Field(12.0, gt=0, description="scale of the local background chroma")
    background_outlier: float = Field(0.03, gt=0, description="redness that leaves a pixel out of the background")
    valid_luma: float = Field(0.25, ge=0, lt=1, description="darker pixels carry no reliable colour")
    polyp_redness: float = Field(0.03, gt=0, description="log(R/G) above the background")
    polyp_core_redness: float = Field(0.09, gt=0, description="a polyp holds pixels at least this red")
    polyp_open_px: int = Field(3, ge=1, description="opening kernel that removes thin vessels")
    polyp_min_area: float = Field(0.001, gt=0, lt=1, description="smallest polyp")
    polyp_max_area: float = Field(0.3, gt=0, le=1, description="largest polyp")
    polyp_min_solidity: float = Field(0.75, gt=0, le=1, description="a dome is compact")
    ulcer_pallor: float = Field(0.03, gt=0, description="log(R/G) below the background")
    ulcer_yellowness: float = Field(0.0, ge=0, description="log(G/B) above the background (highlights are white)")
    ulcer_rim_redness: float = Field(-0.01, description="least log(R/G) of the rim over the background")
    ulcer_open_px: int = Field(3, ge=1, description="opening kernel that removes specks")
    ulcer_rim_px: int = Field(2, ge=1, description="width of the rim around an ulcer")
    ulcer_min_area: float = Field(0.001, gt=0, lt=1, description="smallest ulcer")
    ulcer_max_area: float = Field(0.3, gt=0, le=1, description="largest ulcer")
    ulcer_min_solidity: float = Field(0.75, gt=0, le=1, description="an ulcer is a compact patch")
    track_min_iou: float = Field(0.2, ge=0, le=1, description="a detection continues the track it overlaps this much")
    track_max_jump: float = Field(0.08, ge=0, description="or whose centroid is this near, in image diagonals")
    track_max_gap: int = Field(5, ge=0, description="frames a track survives unseen")


class ProposeParams(Section):
    backend: ProposerBackend = ProposerBackend.CLASSICAL
    prompts: tuple[InstanceClass, ...] = (
        InstanceClass.POLYP,
        InstanceClass.ULCER,
        InstanceClass.STENOSIS,
        InstanceClass.LUMEN,
    )
    min_area_px: int = Field(30, ge=1, description="smaller proposed masks are dropped")
    sam3: Sam3Params = Sam3Params()
    classical: ClassicalParams = ClassicalParams()


class ReviewExportParams(Section):
    cvat_masks: bool = Field(False, description="CVAT tasks carry masks (CVAT RLE) instead of polygons")
    labelstudio_stride: int = Field(20, ge=1, description="every n-th frame becomes a Label Studio task")


class ReviewParams(Section):
    dir: str = Field("data/annotations/cvat", description="the reviewed files (the annotators' exports)")
    format: str = Field("cvat", pattern="^(cvat|coco|labelstudio)$", description="their exchange format")
    accept_iou: float = Field(0.9, gt=0, le=1, description="a reviewed mask this close to its proposal is accepted")
    match_iou: float = Field(0.3, gt=0, le=1, description="below this a reviewed mask matches no proposal")
    lenient: bool = Field(False, description="quarantine bad elements into the report instead of failing")
    label_map: dict[str, str] = Field(default_factory=dict, description="tool label -> our class or event")


class SplitParams(Section):
    """Split assignment by recording (SPEC §3.14); the three fractions sum to 1."""

    seed: int = Field(20261212, ge=0, description="seeds the shuffle of each organ's recordings")
    train: float = Field(0.8, gt=0, le=1)
    val: float = Field(0.1, ge=0, le=1)
    test: float = Field(0.1, ge=0, le=1)

    @property
    def fractions(self) -> dict[Split, float]:
        """The fraction of each split, in split order."""
        return {s: getattr(self, s.value) for s in Split}

    def model_post_init(self, context: object, /) -> None:
        total = self.train + self.val + self.test
        if abs(total - 1) > 1e-9:
            raise ValueError(f"split fractions train + val + test must sum to 1, got {total:g}")


class AugmentParams(Section):
    """Training-split augmentation (SPEC §3.15): what each variant's parameters are drawn from.

    Factor ranges are (low, high), drawn uniformly; 1 leaves the image unchanged.
    """

    variants: int = Field(1, ge=0, description="variants per training recording (SPEC 15: about 7; the demo 1)")
    seed: int = Field(20261212, ge=0, description="with the recording and variant index, seeds each variant")
    rotation_max_deg: float = Field(45.0, ge=0, le=45, description="rotation drawn uniformly in +-this")
    hflip_probability: float = Field(0.5, ge=0, le=1)
    vflip_probability: float = Field(0.5, ge=0, le=1)
    brightness: tuple[float, float] = Field((0.75, 1.25), description="intensity factor range")
    contrast: tuple[float, float] = Field((0.75, 1.25), description="factor range, about the mean grey")
    saturation: tuple[float, float] = Field((0.75, 1.25), description="factor range, about each pixel's grey")
    colour_gain: float = Field(0.08, ge=0, lt=1, description="per-channel RGB gains drawn in 1 +- this")
    blur_sigma_max: float = Field(1.5, ge=0, description="Gaussian blur sigma drawn in [0, this] px")
    write_frames: bool = Field(False, description="also write each variant's stride frames (else render on the fly)")

    def model_post_init(self, context: object, /) -> None:
        for name in ("brightness", "contrast", "saturation"):
            low, high = getattr(self, name)
            if not 0 < low <= high:
                raise ValueError(f"{name} range must satisfy 0 < low <= high, got ({low:g}, {high:g})")


class PhotometricParams(Section):
    """The embedded photometric depth estimator (pipeline/pointmaps/photometric.py).

    Levels are fractions of full scale of the 8-bit, gamma-encoded frame.
    """

    gamma: float = Field(2.2, gt=0, description="the camera's encoding gamma: linear = encoded ** gamma")
    vignetting: float = Field(
        0.45, ge=0, lt=1, description="brightness lost at the image corner (the phantom camera's); 0: none"
    )
    blur_sigma_px: float = Field(1.0, ge=0, description="Gaussian blur of the linear luminance (noise, texture)")
    dark_level: float = Field(0.06, gt=0, lt=1, description="a pixel whose brightest channel is darker: no depth")
    saturation_level: float = Field(0.98, gt=0, le=1, description="a channel at or above this is clipped")
    specular_ratio: float = Field(1.5, gt=1, description="highlight: linear luminance this many times its local median")
    specular_window_px: int = Field(15, ge=3, description="odd side of the local-median window")
    mask_dilate_px: int = Field(2, ge=0, description="highlights and clipped pixels grow by this radius")

    def model_post_init(self, context: object, /) -> None:
        if self.specular_window_px % 2 == 0:
            raise ValueError(f"specular_window_px must be odd, got {self.specular_window_px}")


class Da3Params(Section):
    """Depth Anything 3, run in its own environment (pipeline/pointmaps/da3.py, ``make da3-env``)."""

    checkpoint: str = Field("models/da3-base", description="local checkpoint directory (from_pretrained)")
    model_id: str = Field("depth-anything/DA3-BASE", description="what the checkpoint is, for provenance")
    process_res: int = Field(504, ge=14, description="longest side DA3 resizes frames to (then to multiples of 14)")
    conf_percentile: float = Field(
        40.0, ge=0, lt=100, description="per view, points under this percentile of DA3's confidence are invalid"
    )
    batch_frames: int = Field(16, ge=1, description="consecutive views DA3 reconstructs together as one scene")
    device: str = Field("auto", pattern="^(auto|cpu|cuda(:[0-9]+)?)$")


class PointMapParams(Section):
    """Per-view point maps (SPEC §3.16, pipeline/pointmaps)."""

    backend: Literal["photometric", "da3"] = Field("photometric", description="photometric: embedded; da3: DA3")
    photometric: PhotometricParams = PhotometricParams()
    da3: Da3Params = Da3Params()


class AssembleParams(Section):
    """The assembled dataset (data/endocausal): its version and the task instruction every sample carries."""

    version: str = Field("0.1.0", pattern=r"^\d+\.\d+\.\d+$", description="dataset version (semver)")
    license: str = Field(
        "unknown", min_length=1, description="the dataset card's license (a Hugging Face license id; set it to publish)"
    )
    instruction: str = Field(
        "Navigate the endoscope through the lumen, traverse the stenosis, reconstruct it and report lesions.",
        min_length=1,
        description="the fixed task instruction of every sample",
    )


class LeRobotParams(Section):
    """The optional LeRobotDataset v3.0 export of data/endocausal (pipeline/stages/export_lerobot.py)."""

    include_augmented: bool = Field(False, description="also export the augmented training variants (re-rendered)")
    episodes_per_file: int = Field(50, ge=1, description="episodes packed into one data parquet and one video file")
    chunks_size: int = Field(1000, ge=1, description="files per chunk directory (LeRobot's chunks_size)")
    robot_type: str = Field("endocausal-3dof-endoscope", min_length=1)


class AuditParams(Section):
    """``endocausal audit``: re-verification of a built dataset (pipeline/audit)."""

    scale_tolerance: float = Field(
        0.005, gt=0, lt=1, description="allowed |p95 of a stored view's valid Z - 1| (float16 rounding)"
    )
    listed: int = Field(200, ge=1, description="violations printed and tabled in the report (violations.json has all)")


class RobotTrialParams(Section):
    """``endocausal robot-trial`` with the simulator backend (pipeline/stages/robot_trial.py)."""

    seed: int = Field(20261212, ge=0, description="draws the trials' motion seeds, the unseen phantoms, random's moves")
    trials_per_procedure: int = Field(
        1, ge=1, description="seen trials per organ, on the sample's phantoms (Table I); the paper's protocol is 36"
    )
    unseen_trials_per_procedure: int = Field(
        0, ge=0, description="trials per organ on phantoms the sample never used (generalisation, reported apart)"
    )
    lockstep: int = Field(
        16, ge=1, description="StenoVLA-3D trials run side by side in one process, each round's decisions in one batch"
    )


class ZeroShotParams(Section):
    """The zero-shot stage (pipeline/stages/zero_shot.py): the test split's recordings re-simulated
    and the seen trials rerun under each domain shift, the policy unchanged."""

    shifts: tuple[DomainShift, ...] = Field(tuple(DomainShift), min_length=1, description="the shifts to run")
    view: ViewShift = ViewShift()
    reflection: ReflectionShift = ReflectionShift()
    deformation: DeformationShift = DeformationShift()
    texture: TextureShift = TextureShift()
    max_decisions: int | None = Field(
        8, ge=1, description="open loop: the first this many decisions of each re-simulated episode (null: all)"
    )
    trials_per_procedure: int = Field(1, ge=1, description="closed-loop trials per organ and shift (the paper: 36)")


class EvaluateParams(Section):
    """Open-loop evaluation (pipeline/stages/evaluate.py): one split's recorded episodes, decoded by train.decode."""

    split: Split = Field(Split.TEST, description="the split whose recorded (unaugmented) episodes are replayed")
    lockstep: int = Field(
        16, ge=1, description="recorded episodes replayed side by side, each round's decisions in one batch"
    )
    max_decisions: int | None = Field(
        None, ge=1, description="the first this many decisions of each episode (null: all)"
    )


class Params(Section):
    seed: int
    executor: ExecutorParams = ExecutorParams()
    sample: SampleParams = SampleParams()
    phantom: PhantomParams
    motors: MotorParams = MotorParams()
    teleop: TeleopParams = TeleopParams()
    ingest: IngestParams = IngestParams()
    labels: LabelParams = LabelParams()
    propose: ProposeParams = ProposeParams()
    review_export: ReviewExportParams = ReviewExportParams()
    review: ReviewParams = ReviewParams()
    split: SplitParams = SplitParams()
    augment: AugmentParams = AugmentParams()
    pointmaps: PointMapParams = PointMapParams()
    assemble: AssembleParams = AssembleParams()
    lerobot: LeRobotParams = LeRobotParams()
    evaluate: EvaluateParams = EvaluateParams()
    audit: AuditParams = AuditParams()
    train: TrainParams = TrainParams()
    runtime: RuntimeParams = RuntimeParams()
    robot_trial: RobotTrialParams = RobotTrialParams()
    zero_shot: ZeroShotParams = ZeroShotParams()


class ParamsError(EndoCausalError, ValueError):
    """params.yaml is missing, unreadable or breaks a constraint."""


def load_params(path: str | Path = "params.yaml") -> Params:
    """Read and validate params.yaml; errors name the file and the offending key."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ParamsError(f"{path}: cannot read parameters: {exc}") from exc
    try:
        return Params.model_validate(raw)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(str(p) for p in err['loc'])}: {err['msg']}" for err in exc.errors())
        raise ParamsError(f"{path}: invalid parameters: {problems}") from exc


DATASET_SECTIONS: frozenset[str] = frozenset(
    {"seed", "sample", "phantom", "motors", "teleop", "ingest", "propose", "review", "labels"}
    | {"split", "augment", "pointmaps", "assemble"}
)  # what data/endocausal is built from; training, evaluation and trials read it but do not change it


def dataset_params(params: Params) -> dict:
    """The sections of ``params`` the assembled dataset depends on, as JSON values (meta/params.json)."""
    return params.model_dump(mode="json", include=set(DATASET_SECTIONS))


def dataset_params_hash(params: Params) -> str:
    """sha256 of the dataset's parameter sections: info.json's params_hash."""
    return hashlib.sha256(params.model_dump_json(include=set(DATASET_SECTIONS)).encode()).hexdigest()


def params_hash(section: BaseModel) -> str:
    """sha256 of a parameter section's canonical JSON: the provenance of what it produced."""
    return hashlib.sha256(section.model_dump_json().encode()).hexdigest()
