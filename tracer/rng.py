"""Counter-based random numbers: u = hash(seed, stream, pixel, sample, dimension).

Every random number of a path is a pure function of its coordinates, so a
render is reproducible whatever the thread count or batch split (pbrt's
hashed sampler idea).  The mixer is the splitmix64 finaliser.
"""
import numpy as np
from numba import njit

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_C1 = np.uint64(0xD1B54A32D192ED03)
_C2 = np.uint64(0xAEF17502108EF2D9)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_INV_2_53 = 1.0 / 9007199254740992.0

# Random dimensions: the camera uses 0-1, then each path vertex gets a block.
DIMS_CAMERA = 2
DIMS_PER_VERTEX = 8
DIM_LIGHT_PICK = 0
DIM_LIGHT_U = 1
DIM_LIGHT_V = 2
DIM_LOBE = 3
DIM_DIR_U = 4
DIM_DIR_V = 5
DIM_ROULETTE = 6
DIM_CLASS_KEEP = 7  # per-class survival of the session's allocation


@njit(cache=True, inline="always")
def mix64(z):
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@njit(cache=True, inline="always")
def path_key(seed, stream, pixel, sample):
    """64-bit key of one path sample. All arguments are non-negative integers."""
    k = mix64(np.uint64(seed) * _GOLDEN + np.uint64(stream))
    k = mix64(k ^ (np.uint64(pixel) * _C1))
    return mix64(k ^ (np.uint64(sample) * _C2))


@njit(cache=True, inline="always")
def uniform(key, dim):
    """A float64 in [0, 1) for dimension ``dim`` of the path with ``key``."""
    return np.float64(mix64(key + np.uint64(dim + 1) * _GOLDEN) >> np.uint64(11)) * _INV_2_53


@njit(cache=True, inline="always")
def vertex_dim(vertex, offset):
    """Dimension index of ``offset`` within the block of path vertex ``vertex`` (1 = visible point)."""
    return DIMS_CAMERA + (vertex - 1) * DIMS_PER_VERTEX + offset


def _mix64_np(z: np.ndarray) -> np.ndarray:
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def path_keys(seed: int, stream: int, pixel: np.ndarray, sample: np.ndarray) -> np.ndarray:
    """numpy twin of ``path_key`` for whole arrays: (n,) uint64 keys."""
    with np.errstate(over="ignore"):
        k = _mix64_np(np.uint64(seed) * _GOLDEN + np.uint64(stream))
        k = _mix64_np(k ^ (np.asarray(pixel).astype(np.uint64) * _C1))
        return _mix64_np(k ^ (np.asarray(sample).astype(np.uint64) * _C2))


def uniform_array(seed: int, stream: int, pixel: np.ndarray, sample: np.ndarray, dim: int) -> np.ndarray:
    """numpy twin of ``uniform(path_key(seed, stream, pixel, sample), dim)`` for whole arrays.

    Used outside the kernels for per-sample decisions (e.g. which skipped pixels are
    probed) that must be as reproducible as the paths themselves.
    """
    k = path_keys(seed, stream, pixel, sample)
    with np.errstate(over="ignore"):
        z = _mix64_np(k + np.uint64(dim + 1) * _GOLDEN)
    return (z >> np.uint64(11)).astype(np.float64) * _INV_2_53
