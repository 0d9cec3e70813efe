"""The component estimators (docs/design.md, section 2) and which of them a scene needs."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import lobes as L
from .path_classes import COMPONENTS  # re-exported: app/ imports it from here

CLASSIFICATIONS = ("pure", "first-lobe")
LOBE_OF_COMPONENT = {"ID": L.DIFFUSE, "IG": L.GLOSSY, "IS": L.SPECULAR}
ESTIMATORS = ("D", *LOBE_OF_COMPONENT, "full")  # the names make_estimator takes


@dataclass(frozen=True)
class Estimator:
    """One path estimator.

    name : "D", "ID", "IG", "IS" (dedicated) or "full" (the routing path tracer)
    records : component classes whose contributions it keeps
    first_mask : lobes allowed when sampling at the visible point
    stream : RNG stream, so estimators are independent of each other
    """

    name: str
    records: tuple[str, ...]
    first_mask: int
    stream: int

    @property
    def record_mask(self) -> int:
        return sum(1 << COMPONENTS.index(c) for c in self.records)

    def class_slots(self) -> np.ndarray:
        """(5,) int32: film slot of each class, -1 for classes not recorded."""
        slots = np.full(len(COMPONENTS), -1, np.int32)
        for i, c in enumerate(self.records):
            slots[COMPONENTS.index(c)] = i
        return slots


def scene_components(lobes_present: int, classification: str = "pure") -> tuple[str, ...]:
    """Components a scene can have: D always; ID/IG/IS for lobes present; H only in
    ``pure`` mode with two or more lobe types (a path mixing lobes needs two kinds)."""
    if classification not in CLASSIFICATIONS:
        raise ValueError(f"classification must be one of {CLASSIFICATIONS}, not {classification!r}")
    comps = ["D"] + [c for c, lobe in LOBE_OF_COMPONENT.items() if lobes_present & lobe]
    if classification == "pure" and bin(lobes_present & L.ALL_LOBES).count("1") >= 2:
        comps.append("H")
    return tuple(comps)


def make_estimator(name: str, components: tuple[str, ...]) -> Estimator:
    """The estimator for ``name`` given the scene's components."""
    if name == "D":
        return Estimator("D", ("D",), L.ALL_LOBES, 1)
    if name in LOBE_OF_COMPONENT:
        return Estimator(name, (name,), LOBE_OF_COMPONENT[name], 2 + list(LOBE_OF_COMPONENT).index(name))
    if name == "full":
        return Estimator("full", tuple(components), L.ALL_LOBES, 5)
    raise ValueError(f"unknown estimator {name!r}")
