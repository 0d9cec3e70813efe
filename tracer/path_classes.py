"""Path classes: the light-transport components a path's contributions belong to.

Classes are indices 0..4: D (direct, including emission seen directly), ID, IG, IS, H
(hybrid), as docs/design.md, section 1, defines them.  A path carries ``label``, the class of the
contributions made at its current vertex, i.e. the class of its eye-side lobes: D at the
visible point, then the class of the first sampled lobe, becoming H in ``pure``
classification as soon as a different lobe is sampled (in ``first-lobe`` it never changes).
"""
from numba import njit

from . import lobes as L

CLASS_D = 0
CLASS_ID = 1
CLASS_IG = 2
CLASS_IS = 3
CLASS_H = 4
N_CLASSES = 5
# The components' names in class-index order, defined here only.
COMPONENTS = ("D", "ID", "IG", "IS", "H")


@njit(cache=True, inline="always")
def lobe_class(lobe):
    if lobe == L.DIFFUSE:
        return CLASS_ID
    if lobe == L.GLOSSY:
        return CLASS_IG
    return CLASS_IS


@njit(cache=True, inline="always")
def next_label(label, lobe, first_lobe_mode):
    """Class of the contributions one vertex further down the path after sampling ``lobe``."""
    c = lobe_class(lobe)
    if label == CLASS_D:
        return c
    if first_lobe_mode or label == c:
        return label
    return CLASS_H


@njit(cache=True, inline="always")
def recorded(cls, record_mask):
    return (record_mask >> cls) & 1


@njit(cache=True, inline="always")
def reachable(label, record_mask, first_lobe_mode):
    """Can a path whose current label is ``label`` still add to a recorded class?"""
    if label == CLASS_D:
        return True
    if recorded(label, record_mask):
        return True
    return (not first_lobe_mode) and label != CLASS_H and recorded(CLASS_H, record_mask) == 1
