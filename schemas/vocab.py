"""Closed vocabularies of the EndoCausal dataset (SPEC §3). Every table stores their string values."""

from __future__ import annotations

from enum import StrEnum


class Organ(StrEnum):
    ESOPHAGUS = "esophagus"
    COLON = "colon"


class LesionClass(StrEnum):
    """Classes of the lesion memory and the episode report (SPEC §3.10, §3.13)."""

    POLYP = "polyp"
    ULCER = "ulcer"
    STENOSIS = "stenosis"


class InstanceClass(StrEnum):
    """Classes of reviewed instance annotations; ``lumen`` is the auxiliary target lumen."""

    STENOSIS = "stenosis"
    POLYP = "polyp"
    ULCER = "ulcer"
    LUMEN = "lumen"


class EventType(StrEnum):
    """Episode events, in the order a valid timeline has them (SPEC §3.5)."""

    USABLE_VIEW = "usable_view"
    STENOSIS_CONFIRMATION = "stenosis_confirmation"
    RECONSTRUCTION_START = "reconstruction_start"
    STENOSIS_ENTRY = "stenosis_entry"
    DISTAL_END_CONFIRMATION = "distal_end_confirmation"
    RECONSTRUCTION_STOP = "reconstruction_stop"
    TERMINATION = "termination"
    RECOVERY = "recovery"  # an interval, anywhere after the usable-view boundary


class RecoveryKind(StrEnum):
    WALL_PROXIMITY = "wall_proximity"
    POOR_VISIBILITY = "poor_visibility"


class Termination(StrEnum):
    COMPLETE = "complete"
    INCOMPLETE = "incomplete"


class NavigationState(StrEnum):
    """n_k (SPEC §3.6)."""

    EXPLORE_LUMEN = "explore_lumen"
    ALIGN_STENOSIS = "align_stenosis"
    PREPARE_STENOSIS_ENTRY = "prepare_stenosis_entry"
    TRAVERSE_STENOSIS = "traverse_stenosis"
    CONFIRM_STENOSIS_END = "confirm_stenosis_end"
    COMPLETED = "completed"
    TERMINATED = "terminated"


class MotionAction(StrEnum):
    """a_k, the 11 discrete motion actions (SPEC §3.7)."""

    UP = "up"
    DOWN = "down"
    LEFT = "left"
    RIGHT = "right"
    UP_LEFT = "up_left"
    UP_RIGHT = "up_right"
    DOWN_LEFT = "down_left"
    DOWN_RIGHT = "down_right"
    FORWARD = "forward"
    BACKWARD = "backward"
    STOP = "stop"


STEERING_ACTIONS: tuple[MotionAction, ...] = tuple(MotionAction)[:8]  # the eight in-plane (8-connected) actions


class ReconstructionAction(StrEnum):
    """The auxiliary reconstruction command (SPEC §3.8)."""

    NO_CHANGE = "no_change"
    ACTIVATE_3D = "activate_3d"
    DEACTIVATE_3D = "deactivate_3d"


class ReconstructionState(StrEnum):
    ON = "ON"
    OFF = "OFF"


class SafetyConstraint(StrEnum):
    """c_k (SPEC §3.9)."""

    NONE = "none"
    AVOID_POLYP_CONTACT = "avoid_polyp_contact"
    KEEP_WALL_CLEARANCE = "keep_wall_clearance"
    WITHDRAW_POOR_VISIBILITY = "withdraw_poor_visibility"


class OpeningShape(StrEnum):
    """Episode-level qualitative opening class, or ``not observable`` per step (SPEC §3.11)."""

    CIRCULAR = "circular"
    ELLIPTICAL = "elliptical"
    SLIT_LIKE = "slit-like"
    CRESCENT = "crescent"
    IRREGULAR = "irregular"
    NOT_OBSERVABLE = "not observable"


OPENING_SHAPE_CLASSES: tuple[OpeningShape, ...] = tuple(s for s in OpeningShape if s is not OpeningShape.NOT_OBSERVABLE)


class TargetSource(StrEnum):
    """What the motion rule aims at (SPEC §3.7): the stenosis, else the annotated lumen, else
    nothing (the logged teleoperation command stands in)."""

    STENOSIS = "stenosis"
    LUMEN = "lumen"
    TELEOP = "teleop"


class ActionSource(StrEnum):
    """Where a motion-action label came from (SPEC §3.7, the label source): an override in
    priority (termination gives stop, a recovery interval backward), else the target's offset by
    the rule, else the logged teleoperation command."""

    TERMINATION = "termination"
    RECOVERY = "recovery"
    STENOSIS = "stenosis"
    LUMEN = "lumen"
    TELEOP = "teleop"


class ReviewStatus(StrEnum):
    ACCEPTED = "accepted"
    EDITED = "edited"
    ADDED = "added"
    DELETED = "deleted"


class ProposerBackend(StrEnum):
    """Who proposed a mask: SAM 3 from a local checkpoint, or the embedded classical proposer."""

    SAM3 = "sam3"
    CLASSICAL = "classical"


class PointMapFrame(StrEnum):
    """The coordinate frame of a point map's XYZ (OpenCV axes: x right, y down, z forward)."""

    CAMERA = "camera"  # the view's own camera: photometric maps, unprojected one frame at a time
    WORLD = "world"  # one frame shared by the views estimated together: DA3's scene (its reference view)


class Split(StrEnum):
    """Dataset split of a recording and of everything derived from it (SPEC §3.14)."""

    TRAIN = "train"
    VAL = "val"
    TEST = "test"


ORIGINAL = "original"
"""The variant name of a recorded (unaugmented) episode; augmented ones are aug-1 .. aug-n."""


class DomainShift(StrEnum):
    """A zero-shot domain shift of the simulated scene (the paper's Table III, in its order)."""

    TEXTURE = "texture"  # mucosa colour and an unseen texture family
    VIEW = "view"  # field of view and entrance pose
    DEFORMATION = "deformation"  # wall motion and fold deformation over time
    REFLECTION = "reflection"  # stronger, moving specular highlights and wet-surface glare


class PolicyName(StrEnum):
    """Who drives the endoscope in a closed-loop trial."""

    EXPERT = "expert"  # the rule-based expert: the labelling rules on the simulator's ground truth
    STENOVLA = "stenovla"  # the trained StenoVLA-3D
    ENDOVLA = "endovla"  # the paper's EndoVLA* baseline: the same backbone trained without geometry fusion or memory
    FORWARD = "forward"  # reference: forward at every decision, stop at the decision budget
    RANDOM = "random"  # reference: a uniformly random motion action, seeded per trial


class TrainedPolicy(StrEnum):
    """The policies trained by this project's stages (``endocausal train --model``), run from a checkpoint."""

    STENOVLA = "stenovla"
    ENDOVLA = "endovla"


TRAINED_POLICIES = frozenset(PolicyName(policy) for policy in TrainedPolicy)


class TrialBackend(StrEnum):
    """Where a closed-loop trial runs."""

    SIM = "sim"  # the phantom simulator
    HARDWARE = "hardware"  # the lab robot: camera and four-motor driver


class Precision(StrEnum):
    """Floating-point precision of a model's weights and activations (torch dtypes of the same names)."""

    FLOAT32 = "float32"
    BFLOAT16 = "bfloat16"
    FLOAT16 = "float16"
