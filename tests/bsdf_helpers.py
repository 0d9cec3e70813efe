"""Helpers shared by the BSDF tests: directions, per-case seeds, the material pdf over many directions."""
import math
import zlib

import numpy as np
from numba import njit

from tracer import bsdf


def seed_of(*params):
    """A fixed seed per test case, so that cases do not share one random stream."""
    return zlib.crc32(repr(params).encode())


def direction(theta_deg, phi_deg=30.0):
    """Unit vector in the local shading frame (z = normal) from polar angles in degrees."""
    t = math.radians(theta_deg)
    p = math.radians(phi_deg)
    return (math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t))


@njit(cache=True)
def pdf_many(materials, m, rho_d, wo, mask, dirs):
    """bsdf_eval's pdf of material ``m`` at each row of ``dirs``."""
    out = np.zeros(dirs.shape[0])
    for k in range(dirs.shape[0]):
        out[k] = bsdf.bsdf_eval(materials, m, rho_d, wo, (dirs[k, 0], dirs[k, 1], dirs[k, 2]), mask)[3]
    return out
