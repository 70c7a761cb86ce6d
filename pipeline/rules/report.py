"""The episode-level lesion report (SPEC §4, Inference): memory heads at 0.5 plus o_{k*};
and what makes a class present in it (SPEC §3.13).

One fixed template, used for the training target, the open-loop Semantic score and the
closed-loop trial's report check.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from schemas.records import Episode
from schemas.vocab import LesionClass, OpeningShape

REPORT_THRESHOLD = 0.5  # SPEC §4: sigmoid probabilities of the presence heads are thresholded at 0.5


@dataclass(frozen=True)
class EpisodeReport:
    polyp: bool
    ulcer: bool
    stenosis: bool
    opening_shape: OpeningShape  # o_{k*}: the last valid per-step opening shape, or not observable

    def text(self) -> str:
        """The report template: presence of each class, then the stenosis opening shape."""
        word = {True: "present", False: "absent"}
        return (
            f"polyp: {word[self.polyp]}; ulcer: {word[self.ulcer]}; stenosis: {word[self.stenosis]}; "
            f"opening shape: {self.opening_shape.value}"
        )

    @classmethod
    def target(cls, episode: Episode) -> EpisodeReport:
        """The annotated report of an episode."""
        return cls(
            episode.report_polyp_present,
            episode.report_ulcer_present,
            episode.report_stenosis_present,
            episode.opening_shape,
        )

    @classmethod
    def predicted(
        cls, probabilities: Mapping[LesionClass, float], step_shapes: Iterable[OpeningShape | None]
    ) -> EpisodeReport:
        """The policy's report: presence heads at REPORT_THRESHOLD and the last valid o_k of the episode."""
        return cls(
            probabilities[LesionClass.POLYP] >= REPORT_THRESHOLD,
            probabilities[LesionClass.ULCER] >= REPORT_THRESHOLD,
            probabilities[LesionClass.STENOSIS] >= REPORT_THRESHOLD,
            last_valid_shape(step_shapes),
        )


def present_classes(
    decision_areas: Iterable[Mapping[LesionClass, float]], min_visible_px: float
) -> frozenset[LesionClass]:
    """SPEC §3.13, for the labels, the trial judge and the expert alike: the classes with a
    reviewed instance (here: its hull) covering at least ``min_visible_px`` pixels at one of the
    episode's decisions. ``decision_areas``: per decision, the largest hull area of each class."""
    return frozenset(c for areas in decision_areas for c, area in areas.items() if visible(area, min_visible_px))


def visible(hull_area: float, min_visible_px: float) -> bool:
    """An instance counts as seen at a decision (SPEC §3.13): its hull covers ``min_visible_px``."""
    return hull_area >= min_visible_px


def last_valid_shape(step_shapes: Iterable[OpeningShape | None]) -> OpeningShape:
    """o_{k*}: the last per-step opening shape that is one of the five classes, else not observable."""
    last = OpeningShape.NOT_OBSERVABLE
    for shape in step_shapes:
        if shape is not None and shape is not OpeningShape.NOT_OBSERVABLE:
            last = shape
    return last
