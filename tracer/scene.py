"""In-memory scene: structure-of-arrays geometry, the material table, emitters, views.

Loaders (``tracer.scene_file``) build a :class:`Scene`; everything here is plain
numpy so kernels can take the arrays directly.  ``Scene.finalize()`` derives
what the kernels need (geometric normals, areas, emitter CDF, lobes present,
ray epsilon) and validates the arrays.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from metric.colour import LUMINANCE_709

from . import lobes as L
from .errors import SceneError

# Ranges the float32 ray queries and the float32 outputs can hold.  Embree's triangle test forms
# products of three coordinates in float32, so coordinates beyond about 1e12 overflow and extents
# below about 1e-12 underflow; ray origins are float32 too, so a model far from the origin
# relative to its size loses its shape (1e4 sizes away its vertices sit 6e-4 of its size apart).
MAX_COORDINATE = 1e10
MIN_EXTENT = 1e-10
MAX_OFFSET = 1e4  # the largest |coordinate| over the bounding box's largest side
# Radiance per channel of emitters and the environment: squares and sums of samples, and the
# float32 images and variances written from them, stay finite with a wide margin.
MAX_RADIANCE = 1e15
# The most pixels a view may have (8192 x 8192); its buffers then take tens of GB.
MAX_PIXELS = 1 << 26
# A triangle is degenerate when twice its area is at most this fraction of its longest edge
# squared (a needle or a point, whatever its size); the test is scale-free, so a tiny lamp in a
# large room stays.  Rounding in the cross product is about 1e-16 of that square.
DEGENERATE_RATIO = 1e-12


def degenerate_triangles(vertices: np.ndarray) -> np.ndarray:
    """(T,) bool: the triangles of (T, 3, 3) ``vertices`` that have no usable normal (zero area
    or a sliver thinner than DEGENERATE_RATIO of its longest edge)."""
    v = np.asarray(vertices, np.float64)
    e01, e02, e12 = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0], v[:, 2] - v[:, 1]
    twice_area = np.linalg.norm(np.cross(e01, e02), axis=1)
    longest = np.max(np.stack([np.einsum("ij,ij->i", e, e) for e in (e01, e02, e12)]), axis=0)
    return twice_area <= DEGENERATE_RATIO * longest


def check_coordinates(values: np.ndarray, where: str) -> None:
    """Refuse coordinates that are not finite or lie beyond MAX_COORDINATE (the loaders call it
    where they can name the mesh and transform; ``Scene.finalize`` checks the whole scene)."""
    flat = np.asarray(values, np.float64).reshape(-1)
    if flat.size == 0:
        return
    bad = ~np.isfinite(flat)
    if np.any(bad):
        raise SceneError(f"{where}: non-finite vertex coordinate {flat[bad][0]}")
    largest = float(np.abs(flat).max())
    if largest > MAX_COORDINATE:
        raise SceneError(f"{where}: vertex coordinate {largest:.3g} is beyond +-{MAX_COORDINATE:g} scene units, "
                         "the range pic renders")


@dataclass
class View:
    """A named pinhole camera. ``fov_deg`` is the vertical field of view."""

    name: str
    eye: np.ndarray  # (3,) float64
    look_at: np.ndarray  # (3,) float64
    up: np.ndarray  # (3,) float64
    fov_deg: float
    width: int
    height: int

    def with_resolution(self, width: int, height: int) -> "View":
        return View(self.name, self.eye, self.look_at, self.up, self.fov_deg, int(width), int(height))


@dataclass
class Textures:
    """All textures (diffuse, glossy-reflectance and emission) packed in one array, linear RGB.

    Texture k occupies rows ``offset[k] : offset[k] + width[k] * height[k]`` of
    ``data``, row-major with row 0 at the top of the image (v = 1).
    """

    data: np.ndarray = field(default_factory=lambda: np.zeros((1, 3)))  # (n_texels, 3) float64
    offset: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # (K,)
    width: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # (K,)
    height: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # (K,)

    @property
    def count(self) -> int:
        return int(self.offset.shape[0])

    def max_of(self, k: int) -> float:
        """The largest channel value of texture ``k``."""
        texels = self.data[self.offset[k]:self.offset[k] + self.width[k] * self.height[k]]
        return float(texels.max()) if texels.size else 0.0


@dataclass
class Scene:
    """A renderable scene.

    Attributes (T triangles, M materials):
      tri_vertices : (T, 3, 3) float64, world-space corners in winding order
      tri_normals  : (T, 3, 3) float64, per-corner shading normals (unit)
      tri_uvs      : (T, 3, 2) float64, per-corner texture coordinates (zeros if none)
      tri_material : (T,) int32, row of ``materials``
      materials    : (M, lobes.N_COLS) float64, see ``tracer.lobes``
      environment  : (3,) float64 constant radiance of rays that leave the scene
      env          : the environment light (``tracer.environment.Environment``: constant, sky or map);
                     finalize() makes it the constant ``environment`` when it is None
    """

    name: str
    tri_vertices: np.ndarray
    tri_normals: np.ndarray
    tri_uvs: np.ndarray
    tri_material: np.ndarray
    materials: np.ndarray
    material_names: list[str]
    views: dict[str, View]
    environment: np.ndarray = field(default_factory=lambda: np.zeros(3))
    env: object = None  # tracer.environment.Environment; None: the constant ``environment``
    textures: Textures = field(default_factory=Textures)
    metric_params: str = "office"
    path: Path | None = None
    # Derived by finalize():
    tri_geo_normal: np.ndarray | None = None  # (T, 3) unit geometric normal (winding order)
    tri_area: np.ndarray | None = None  # (T,)
    emitter_tri: np.ndarray | None = None  # (E,) int32 emissive triangles
    emitter_cdf: np.ndarray | None = None  # (E,) float64 CDF of the light-selection pmf (half power, half uniform)
    emitter_power: float = 0.0
    emitter_tri_power: np.ndarray | None = None  # (E,) float64 luminance power of each emitter (texture averaged)
    env_select: float = 0.0  # probability that next-event estimation samples the environment
    epsilon: float = 1e-4
    extent: float = 1.0
    radius: float = 1.0  # of the bounding sphere (half the box diagonal)
    _env_arrays: tuple | None = None
    # One-line notices of what loading supplied ("views": the auto view, "light": the default sky),
    # printed by the command-line tools as "pic CMD: note: ..." lines.
    notices: dict[str, str] = field(default_factory=dict)
    # Where each view's resolution was given ("scene.toml: views.main.resolution"), for messages
    # about it; a view not listed has the loader's default.
    resolution_from: dict[str, str] = field(default_factory=dict)
    _bvh: object = None
    _light_grid: object = None

    # ------------------------------------------------------------------ derived
    def finalize(self) -> "Scene":
        where = str(self.path) if self.path else self.name
        v = np.ascontiguousarray(self.tri_vertices, dtype=np.float64)
        if v.ndim != 3 or v.shape[1:] != (3, 3) or v.shape[0] == 0:
            raise SceneError(f"{where}: geometry: no triangles")
        if not np.all(np.isfinite(v)):
            raise SceneError(f"{where}: geometry: non-finite vertex coordinates")
        check_coordinates(v, f"{where}: geometry")
        self.tri_vertices = v
        self.tri_normals = np.ascontiguousarray(self.tri_normals, dtype=np.float64)
        self.tri_uvs = np.ascontiguousarray(self.tri_uvs, dtype=np.float64)
        self.tri_material = np.ascontiguousarray(self.tri_material, dtype=np.int32)
        self.materials = np.ascontiguousarray(self.materials, dtype=np.float64)
        self.environment = np.asarray(self.environment, dtype=np.float64).reshape(3)
        if self.materials.ndim != 2 or self.materials.shape[1] != L.N_COLS:
            raise SceneError(f"{where}: materials: table has wrong shape {self.materials.shape}")
        if self.tri_material.min() < 0 or self.tri_material.max() >= self.materials.shape[0]:
            raise SceneError(f"{where}: geometry: triangle refers to a missing material")
        self._check_materials(where)
        lo, hi = v.reshape(-1, 3).min(0), v.reshape(-1, 3).max(0)
        centre_scale = _check_scale(lo, hi, where)
        cross = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        length = np.linalg.norm(cross, axis=1)
        self.extent = float(np.max(hi - lo)) or 1.0
        self.radius = 0.5 * float(np.linalg.norm(hi - lo)) or 1.0
        # Degenerate triangles would give NaN normals: loaders drop them; refuse any left.
        if np.any(degenerate_triangles(v)):
            raise SceneError(f"{where}: geometry: degenerate (zero-area) triangles remain")
        self.tri_geo_normal = cross / length[:, None]
        self.tri_area = 0.5 * length
        n = self.tri_normals
        nl = np.linalg.norm(n, axis=2)
        bad = ~np.isfinite(nl) | (nl < 1e-8)
        if np.any(bad):  # fall back to the geometric normal where a shading normal is unusable
            n = np.where(bad[..., None], self.tri_geo_normal[:, None, :], n)
            nl = np.linalg.norm(n, axis=2)
        self.tri_normals = np.ascontiguousarray(n / nl[..., None])
        # Float32 BVH: ray origins are offset by an epsilon scaled to the model's size, and to
        # at least 8 float32 steps of its coordinates (far from the origin those steps are
        # coarser than the model's size allows for).
        self.epsilon = max(2e-5 * self.extent, 1e-6 * centre_scale)
        self._build_emitters()
        self._light_grid = None
        self.set_environment(self.env)
        return self

    def set_environment(self, env) -> None:
        """Make ``env`` (an ``Environment``, or None for the constant ``environment``) the scene's
        environment light and split next-event estimation between it and the emissive triangles
        (``tracer.environment.selection_probability``)."""
        from .environment import Environment, selection_probability

        if env is None:
            env = Environment.constant(self.environment)
        peak = env.peak_radiance()
        if not peak <= MAX_RADIANCE:
            what = f"environment map {env.source}" if env.kind == "map" else "environment"
            raise SceneError(f"{self.path or self.name}: {what}: radiance {peak:.4g} is beyond the supported "
                             f"range (at most {MAX_RADIANCE:g} per channel)")
        self.env = env
        if env.kind == "constant":
            self.environment = np.asarray(env.radiance, np.float64).reshape(3).copy()
        self.env_select = selection_probability(env, self.emitter_power, self.radius)
        self._env_arrays = None

    @property
    def env_arrays(self) -> tuple:
        """(params, texels, row_cdf, col_cdf) of the environment for the kernels (``tracer.env_kernels``)."""
        if self._env_arrays is None:
            self._env_arrays = self.env.kernel_arrays(self.env_select)
        return self._env_arrays

    @property
    def has_lights(self) -> bool:
        """Whether anything emits: an emissive triangle or a non-black environment."""
        return bool(self.emitter_tri.size) or not self.env.is_black

    def _check_materials(self, where: str) -> None:
        """Every parameter finite and non-negative; rho_d + rho_g + rho_s <= 1 per channel."""
        m = self.materials
        for i, name in enumerate(self.material_names):
            row = m[i]
            if not np.all(np.isfinite(row)):
                raise SceneError(f"{where}: materials.{name}: non-finite parameter")
            if np.any(row[:L.TEX_D] < 0) or np.any(row[L.TEX_D + 1:] < 0):
                raise SceneError(f"{where}: materials.{name}: negative parameter")
            for column, first, label in ((L.TEX_D, 0, "diffuse"), (L.TEX_G, 1, "glossy"), (L.TEX_E, 1, "emission")):
                index = row[column] - first
                if index != int(index) or index < -1 or index >= self.textures.count:
                    raise SceneError(f"{where}: materials.{name}: {label} texture {row[column]:g} does not exist "
                                     f"({self.textures.count} textures)")
            emit = row[L.EMIT:L.EMIT + 3].max()
            if row[L.TEX_E] > 0 and emit > 0:
                emit *= self.textures.max_of(int(row[L.TEX_E]) - 1)
            if not emit <= MAX_RADIANCE:
                raise SceneError(f"{where}: materials.{name}: emission {emit:.4g} is beyond the supported range "
                                 f"(at most {MAX_RADIANCE:g} per channel)")
            # A texture's scale is checked by its loader (per texel).
            rho = row[L.RHO_D:L.RHO_D + 3] * (row[L.TEX_D] < 0)
            rho = rho + row[L.RHO_G:L.RHO_G + 3] * (row[L.GLOSSY_MODEL] > 0) * (row[L.TEX_G] == 0)
            rho = rho + row[L.RHO_S:L.RHO_S + 3] * (row[L.SPECULAR_MODEL] > 0)
            if np.any(rho > 1.0 + 1e-9):
                raise SceneError(f"{where}: materials.{name}: rho_d + rho_g + rho_s = {rho.max():.4g} > 1")

    def _build_emitters(self) -> None:
        """Emissive triangles and the light-selection pmf.

        A triangle's power is its emission times the mean of its emission texture over the
        triangle's uv footprint (``texture_kernels.triangle_texture_means``), times its area
        (and 2 when two-sided).  Triangles whose emission reads black everywhere are no emitters:
        next-event estimation never picks them, and should one still glow somewhere between the
        texture reads, BSDF sampling alone finds it (its MIS weight is 1 where the light pdf is 0),
        so the estimate stays unbiased.
        """
        from .texture_kernels import triangle_texture_means

        emit = self.materials[self.tri_material, L.EMIT:L.EMIT + 3]
        candidates = np.nonzero(np.any(emit > 0, axis=1))[0]
        emit = emit[candidates]
        tex = self.materials[self.tri_material[candidates], L.TEX_E].astype(np.int64) - 1
        if np.any(tex >= 0):
            tx = self.textures
            emit = emit * triangle_texture_means(tx.data, tx.offset, tx.width, tx.height, tex, self.tri_uvs,
                                                 candidates.astype(np.int64), 4, 64)
        lum = emit @ LUMINANCE_709
        sides = np.where(self.materials[self.tri_material[candidates], L.TWO_SIDED_EMIT] > 0.5, 2.0, 1.0)
        power = lum * self.tri_area[candidates] * sides
        keep = power > 0
        idx = candidates[keep].astype(np.int32)
        power = power[keep]
        self.emitter_tri = idx
        self.emitter_tri_power = power
        if idx.size:
            # Half by power, half uniform over emissive triangles: power alone starves the
            # dimmer lights of a room when one bright source (a sun through a window) is
            # mostly occluded.  Any positive pmf is unbiased; MIS uses the same one.
            p = power / power.sum()
            pmf = 0.5 * p + 0.5 / idx.size
            self.emitter_power = float(power.sum())
            cdf = np.cumsum(pmf)
            self.emitter_cdf = cdf / cdf[-1]
        else:
            self.emitter_power = 0.0
            self.emitter_cdf = np.zeros(0)

    # ------------------------------------------------------------------ queries
    @property
    def triangle_count(self) -> int:
        return int(self.tri_vertices.shape[0])

    def lobes_present(self) -> int:
        """Bit mask of the lobes any material in the scene has (``tracer.lobes.Lobe``)."""
        used = np.unique(self.tri_material)
        return int(np.bitwise_or.reduce(L.material_lobes(self.materials[used]))) if used.size else 0

    def view(self, name: str | None) -> View:
        if name is None:
            if not self.views:
                raise SceneError(f"{self.path or self.name}: views: the scene has no views "
                                 "(give a camera with --eye/--look-at)")
            name = next(iter(self.views))
        if name not in self.views:
            known = ", ".join(self.views) or "none"
            raise SceneError(f"{self.path or self.name}: views: no view named {name!r} (known: {known})")
        return self.views[name]

    @property
    def light_grid(self):
        """Spatial light selection (``tracer.light_grid``), built on first use; off (the scene
        pmf alone) with fewer than two groups of emitters."""
        if self._light_grid is None:
            from . import light_grid

            self._light_grid = light_grid.build(self)
        return self._light_grid

    @property
    def bvh(self):
        """The embree BVH, built on first use (see ``tracer.bvh``)."""
        if self._bvh is None:
            from .bvh import Bvh

            self._bvh = Bvh(self.tri_vertices)
        return self._bvh


def _check_scale(lo: np.ndarray, hi: np.ndarray, where: str) -> float:
    """The largest |coordinate| of the bounding box [lo, hi] (within MAX_COORDINATE: see
    :func:`check_coordinates`), once the box is known to be large enough (MIN_EXTENT) and near
    enough to the origin (MAX_OFFSET) for the ray queries; SceneError if not."""
    reach = float(np.max(np.abs(np.concatenate([lo, hi]))))
    extent = float(np.max(hi - lo))
    if extent < MIN_EXTENT:
        raise SceneError(f"{where}: geometry: the model is {extent:.4g} scene units across; pic renders "
                         f"models of at least {MIN_EXTENT:g} (scale the model up)")
    if reach > MAX_OFFSET * extent:
        raise SceneError(f"{where}: geometry: the model is {extent:.4g} across and {reach:.4g} from the origin; "
                         f"pic renders models within {MAX_OFFSET:g} times their size of the origin "
                         "(move the model near the origin)")
    return reach or 1.0
