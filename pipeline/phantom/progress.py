"""Ground-truth milestones of a procedure in the phantom (SPEC §3.5 events).

The scripted teleoperator (recording the sample) and the rule-based expert policy (robot
trials) decide from the same predicates when the stenosis is confirmed, when entry is
prepared, when the tip has entered and passed the stenosis, and when the wall is too close.
"""

from __future__ import annotations

import numpy as np

from pipeline.config import TeleopParams
from pipeline.phantom.anatomy import Stenosis
from pipeline.phantom.render import STENOSIS

CONFIRM_MIN_FRACTION = 0.0015  # the opening must cover at least this share of the image to be confirmed
ALIGNED_DECISIONS = 2  # consecutive centred (forward) decisions before entry is prepared
ENTRY_TOLERANCE_MM = 0.5  # the tip counts as inside this far before the stenosis entry
PAST_EXIT_MM = 3.0  # the tip has passed the stenosis this far beyond its exit
WALL_RECOVERY_FRAMES = 8  # a wall-proximity withdrawal lasts this many frames


def stenosis_confirmed(instances: np.ndarray, s_mm: float, stenosis: Stenosis, params: TeleopParams) -> bool:
    """The opening is large in view and the tip within ``confirm_distance_mm`` of the entry."""
    opening_px = int(np.count_nonzero(instances == STENOSIS))
    return (
        opening_px >= CONFIRM_MIN_FRACTION * instances.size and stenosis.entry_mm - s_mm <= params.confirm_distance_mm
    )


def ready_for_entry(aligned: int, s_mm: float, stenosis: Stenosis, params: TeleopParams) -> bool:
    """Centred for ``ALIGNED_DECISIONS`` decisions and within ``prepare_distance_mm`` of the entry."""
    return aligned >= ALIGNED_DECISIONS and stenosis.entry_mm - s_mm <= params.prepare_distance_mm


def entered(s_mm: float, stenosis: Stenosis) -> bool:
    """The tip is at the stenosis entry."""
    return s_mm >= stenosis.entry_mm - ENTRY_TOLERANCE_MM


def past_stenosis(s_mm: float, stenosis: Stenosis) -> bool:
    """The tip has come out of the stenosis's distal end."""
    return s_mm >= stenosis.exit_mm + PAST_EXIT_MM


def in_normal_lumen(s_mm: float, stenosis: Stenosis) -> bool:
    """The tip is past the stenosis's distal shoulder, where the wall no longer narrows."""
    return s_mm >= stenosis.normal_lumen_mm


def wall_too_close(wall_clearance_mm: float, params: TeleopParams) -> bool:
    """The wall is nearer the tip than ``wall_clearance_mm``: withdraw."""
    return wall_clearance_mm < params.wall_clearance_mm
