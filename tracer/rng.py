"""Counter-based random numbers: u = f(seed, stream, pixel, sample, dimension).

Every random number of a path is a pure function of its coordinates, so a
render is reproducible whatever the thread count or batch split (pbrt's
hashed sampler idea).  The mixer is the splitmix64 finaliser.

Two samplers read the same path key.  ``uniform`` hashes the key and the
dimension: independent numbers (Mitsuba's ``independent`` sampler).
``sample_1d`` / ``sample_2d`` instead give the pixel's samples, dimension by
dimension, as an Owen-scrambled Sobol sequence (its first two dimensions, a
(0,2)-sequence): the first 2^k samples of a pixel are stratified in every
pair of dimensions, one point per 2^-k cell of each elementary grid.  Each
dimension pair shuffles the sample order with its own nested scramble of the
index (Burley 2020, "Practical hash-based Owen scrambling"), which keeps the
pairs statistically independent of each other ("padding"), and scrambles the
point's digits (nested uniform scrambling, the Laine-Karras hash with
Vegdahl's constants), so every point is uniform on [0,1)^2 and the estimate
stays unbiased whichever subset of a pixel's samples is taken.

Key layout: the high 40 bits hash (seed, stream, pixel, sample >> 24), the
low 24 bits hold sample mod 2^24 with its bits reversed (the digit order the
scrambles work in), so the Sobol index is in the key and every block of 2^24
samples of a pixel gets fresh scrambles.
"""
import numbers

import numpy as np
from numba import njit

# Seeds reach the kernels as int64 and the key hashes them as uint64: 0 .. 2^63 - 1.
MAX_SEED = 2**63 - 1


def check_seed(seed, where: str = "seed") -> int:
    """``seed`` as an int, or a ValueError naming the range the RNG takes."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or not 0 <= int(seed) <= MAX_SEED:
        raise ValueError(f"{where} must be an integer in [0, 2^63 - 1 = {MAX_SEED}], got {seed!r}")
    return int(seed)


def derived_seed(seed: int, offset: int) -> int:
    """A second seed from ``seed`` (seed + offset, wrapped into the seed range)."""
    return (int(seed) + int(offset)) % (MAX_SEED + 1)

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_C1 = np.uint64(0xD1B54A32D192ED03)
_C2 = np.uint64(0xAEF17502108EF2D9)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_INV_2_53 = 1.0 / 9007199254740992.0
_INV_2_32 = 1.0 / 4294967296.0
_LOW24 = np.uint64(0xFFFFFF)
_HIGH40 = np.uint64(0xFFFFFFFFFF000000)
_M32 = np.uint64(0xFFFFFFFF)
# Shift counts and masks of the kernels as uint64 constants.  Written inline as np.uint64(n),
# each is a call in numba's IR, and numba copies an inlined function's IR into the caller at
# every call site, so the sampler's draws made much of the megakernel's IR and of its cold
# compile (docs/speed.md, section 7).
_U1 = np.uint64(1)
_U2 = np.uint64(2)
_U4 = np.uint64(4)
_U8 = np.uint64(8)
_U11 = np.uint64(11)
_U16 = np.uint64(16)
_U24 = np.uint64(24)
_U27 = np.uint64(27)
_U30 = np.uint64(30)
_U31 = np.uint64(31)
_U32 = np.uint64(32)
_U255 = np.uint64(255)
_UX55555555 = np.uint64(0x55555555)
_UX33333333 = np.uint64(0x33333333)
_UX0F0F0F0F = np.uint64(0x0F0F0F0F)
_UX00FF00FF = np.uint64(0x00FF00FF)

# Random dimensions: the camera uses 0-1, then each path vertex gets a block.
DIMS_CAMERA = 2
DIMS_PER_VERTEX = 8
DIM_LIGHT_PICK = 0  # with DIM_LOBE: one stratified pair
DIM_LOBE = 1
DIM_LIGHT_U = 2
DIM_LIGHT_V = 3
DIM_DIR_U = 4
DIM_DIR_V = 5
DIM_ROULETTE = 6
DIM_CLASS_KEEP = 7  # per-class survival of the session's allocation


@njit(cache=True, inline="always")
def mix64(z):
    z = (z ^ (z >> _U30)) * _M1
    z = (z ^ (z >> _U27)) * _M2
    return z ^ (z >> _U31)


@njit(cache=True, inline="always")
def path_key(seed, stream, pixel, sample):
    """64-bit key of one path sample (layout in the module docstring). All arguments are
    non-negative integers."""
    s = np.uint64(sample)
    k = mix64(np.uint64(seed) * _GOLDEN + np.uint64(stream))
    k = mix64(k ^ (np.uint64(pixel) * _C1))
    k = mix64(k ^ ((s >> _U24) * _C2))
    return (k & _HIGH40) | (_reverse32(s & _LOW24) >> _U8)


@njit(cache=True, inline="always")
def uniform(key, dim):
    """A float64 in [0, 1) for dimension ``dim`` of the path with ``key``."""
    return np.float64(mix64(key + np.uint64(dim + 1) * _GOLDEN) >> _U11) * _INV_2_53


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
    s = np.asarray(sample).astype(np.uint64)
    with np.errstate(over="ignore"):
        k = _mix64_np(np.uint64(seed) * _GOLDEN + np.uint64(stream))
        k = _mix64_np(k ^ (np.asarray(pixel).astype(np.uint64) * _C1))
        k = _mix64_np(k ^ ((s >> np.uint64(24)) * _C2))
    return (k & _HIGH40) | _reverse24_np(s & _LOW24)


_REV8 = np.array([int(f"{v:08b}"[::-1], 2) for v in range(256)], np.uint64)


def _reverse24_np(s: np.ndarray) -> np.ndarray:
    """Bit reversal of 24-bit values, a byte at a time."""
    b = np.uint64(255)
    return ((_REV8[s & b] << np.uint64(16)) | (_REV8[(s >> np.uint64(8)) & b] << np.uint64(8))
            | _REV8[(s >> np.uint64(16)) & b])


def replicate_samples(sample: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(key sample, replicate) of each sample number of a replicated pixel.

    Sample s belongs to replicate r = s mod 2 and is sample s // 2 of that replicate's own
    sequence, which the key's hashed half keeps apart (sample >> 24 there carries r), so
    the two replicates are independently scrambled Sobol sequences (each a (0,2)-sequence
    on its own).  The mean of either replicate is unbiased and they are independent, so
    their difference estimates the variance of the pixel mean without bias, which a
    stratified sequence's own sample variance does not (``tracer.film``).  A bijection on
    the non-negative integers: every key stays distinct.
    """
    s = np.asarray(sample, np.int64)
    r = s & 1
    half = s >> 1
    key_sample = ((half >> 24) << 25) | (r << 24) | (half & 0xFFFFFF)
    return key_sample, r.astype(np.int8)


def sample_index(key):
    """The sample number mod 2^24 that ``key`` holds (numpy or int)."""
    return _reverse24_np(np.asarray(key, np.uint64) & _LOW24)


def uniform_array(seed: int, stream: int, pixel: np.ndarray, sample: np.ndarray, dim: int) -> np.ndarray:
    """numpy twin of ``uniform(path_key(seed, stream, pixel, sample), dim)`` for whole arrays.

    Used outside the kernels for per-sample decisions (e.g. which skipped pixels are
    probed) that must be as reproducible as the paths themselves.
    """
    k = path_keys(seed, stream, pixel, sample)
    with np.errstate(over="ignore"):
        z = _mix64_np(k + np.uint64(dim + 1) * _GOLDEN)
    return (z >> np.uint64(11)).astype(np.float64) * _INV_2_53


# --- Owen-scrambled Sobol (sample_1d / sample_2d) ----------------------------------------

def _sobol_dim1_reversed_tables() -> np.ndarray:
    """(3, 256) tables: bit-reversed second Sobol dimension of an index's three low bytes.

    Its generator matrix is Pascal's triangle mod 2: column k (index bit k) is v_k with
    v_0 = 2^31, v_k = v_{k-1} ^ (v_{k-1} >> 1).  The tables hold the columns' XORs already
    bit-reversed, as the digit scramble below works on reversed values."""
    cols = [0x80000000]
    for _ in range(23):
        cols.append(cols[-1] ^ (cols[-1] >> 1))
    rev = [int(f"{c:032b}"[::-1], 2) for c in cols]
    t = np.zeros((3, 256), np.uint64)
    for b in range(3):
        for v in range(256):
            x = 0
            for j in range(8):
                if v >> j & 1:
                    x ^= rev[8 * b + j]
            t[b, v] = x
    return t


_SOBOL1_REV = _sobol_dim1_reversed_tables()
_LK1 = np.uint64(0x3D20ADEA)
_LK2 = np.uint64(0x05526C56)
_LK3 = np.uint64(0x53A22864)
_HALF = np.float64(0.5)


@njit(cache=True, inline="always")
def _reverse32(x):
    x = ((x >> _U1) & _UX55555555) | ((x & _UX55555555) << _U1)
    x = ((x >> _U2) & _UX33333333) | ((x & _UX33333333) << _U2)
    x = ((x >> _U4) & _UX0F0F0F0F) | ((x & _UX0F0F0F0F) << _U4)
    x = ((x >> _U8) & _UX00FF00FF) | ((x & _UX00FF00FF) << _U8)
    return ((x >> _U16) | (x << _U16)) & _M32


@njit(cache=True, inline="always")
def _lk_hash(x, seed):
    """A 32-bit bijection in which each bit depends only on itself and lower bits (and the
    seed): applied to bit-reversed digits it is a nested uniform (Owen) scramble."""
    x = (x ^ (x * _LK1)) & _M32
    x = (x + seed) & _M32
    x = (x * ((seed >> _U16) | _U1)) & _M32
    x = (x ^ (x * _LK2)) & _M32
    return (x ^ (x * _LK3)) & _M32


@njit(cache=True, inline="always")
def _pair_seeds(key, dim):
    """Three 32-bit seeds of dimension (pair) ``dim`` of the key's pixel: shared by all its
    samples in a 2^24 block."""
    h = mix64((key & _HIGH40) + np.uint64(dim + 1) * _GOLDEN)
    return h & _M32, h >> _U32, (h * _C1) >> _U32


@njit(cache=True, inline="always")
def _shuffled_index(key, s_shuffle):
    """The sample's index in the pixel's Sobol sequence, permuted by a nested scramble (an
    aligned block of 2^k indices maps onto an aligned block, so prefixes stay stratified).
    The key holds the index bit-reversed, the order the scramble works in."""
    return _reverse32(_lk_hash((key & _LOW24) << _U8, s_shuffle)) & _LOW24


@njit(cache=True, inline="always")
def sample_1d(key, dim):
    """One Owen-scrambled van der Corput number in (0, 1) for dimension ``dim``."""
    s0, s1, _ = _pair_seeds(key, dim)
    i = _shuffled_index(key, s0)
    # van der Corput is reverse(i); its nested scramble reverse(lk(reverse(.))) folds to this.
    return (np.float64(_reverse32(_lk_hash(i, s1))) + _HALF) * _INV_2_32


# Not inline="always" (LLVM inlines it all the same): numba's IR inlining copied its statements
# into the megakernel at each of its five draws, which lengthened a cold compile.
@njit(cache=True)
def sample_2d(key, dim):
    """A point in (0, 1)^2 for dimensions ``dim``, ``dim + 1``: the first two Sobol
    dimensions, Owen scrambled."""
    s0, s1, s2 = _pair_seeds(key, dim)
    i = _shuffled_index(key, s0)
    y_rev = (_SOBOL1_REV[0, i & _U255] ^ _SOBOL1_REV[1, (i >> _U8) & _U255]
             ^ _SOBOL1_REV[2, i >> _U16])
    x = _reverse32(_lk_hash(i, s1))
    y = _reverse32(_lk_hash(y_rev, s2))
    return (np.float64(x) + _HALF) * _INV_2_32, (np.float64(y) + _HALF) * _INV_2_32


@njit(cache=True, inline="always")
def draw_1d(key, dim, lds):
    """Dimension ``dim`` of the path: ``sample_1d`` if ``lds`` else ``uniform``."""
    if lds:
        return sample_1d(key, dim)
    return uniform(key, dim)


@njit(cache=True, inline="always")
def draw_2d(key, dim, lds):
    """Dimensions ``dim``, ``dim + 1`` of the path: ``sample_2d`` if ``lds`` else two ``uniform``."""
    if lds:
        return sample_2d(key, dim)
    return uniform(key, dim), uniform(key, dim + 1)
