"""Lesion presence and memory-write labels (SPEC §3.10) and the episode report (§3.13).

present_j: a reviewed instance of class j is in the frame. write_j: present and either the
first sighting of class j in the episode, or its visible hull area (the largest instance
of the class in the frame) exceeds the largest seen so far by more than ``write_margin``
(relative: area > best * (1 + write_margin)). Both use only the frames seen so far.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from schemas.vocab import LesionClass


@dataclass
class LesionMemory:
    """The causal state of the write rule: the largest area seen per class."""

    write_margin: float
    best: dict[LesionClass, float] = field(default_factory=dict)

    def labels(self, areas: Mapping[LesionClass, float]) -> tuple[dict[LesionClass, bool], dict[LesionClass, bool]]:
        """(present, write) per class for a frame's visible areas, without updating."""
        present = {c: c in areas for c in LesionClass}
        write = {
            c: present[c] and (c not in self.best or areas[c] > self.best[c] * (1 + self.write_margin))
            for c in LesionClass
        }
        return present, write

    def observe(self, areas: Mapping[LesionClass, float]) -> tuple[dict[LesionClass, bool], dict[LesionClass, bool]]:
        """(present, write) for a decision's frame, then remember its areas."""
        labels = self.labels(areas)
        for c, area in areas.items():
            self.best[c] = max(self.best.get(c, 0.0), area)
        return labels
