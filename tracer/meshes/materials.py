"""What both mesh readers return: a triangle soup and its materials' lobe parameters."""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import lobes as L

log = logging.getLogger("tracer.scene")

# Fresnel reflectance at normal incidence that glTF assumes for dielectrics.
GLTF_DIELECTRIC_F0 = 0.04
# GGX with alpha = 0 is a delta lobe the glossy sampler cannot represent.
GLTF_MIN_ALPHA = 1e-3


def _zeros3() -> np.ndarray:
    return np.zeros(3)


@dataclass
class MaterialSpec:
    """Lobe parameters of one material before it becomes a row of the material table."""

    name: str
    rho_d: np.ndarray = field(default_factory=_zeros3)  # multiplier of the texture when there is one
    rho_g: np.ndarray = field(default_factory=_zeros3)
    glossy_model: int = L.GlossyModel.NONE
    alpha_x: float = 0.1
    alpha_y: float = 0.1
    phong_n: float = 1.0
    rho_s: np.ndarray = field(default_factory=_zeros3)
    specular_model: int = L.SpecularModel.NONE
    ior: float = 1.5
    emission: np.ndarray = field(default_factory=_zeros3)
    two_sided: bool = False
    texture_path: Path | None = None  # an image file ...
    texture_image: np.ndarray | None = None  # ... or decoded linear texels (embedded in glTF)
    texture_where: str = ""  # file and field that named the texture, for errors
    glossy_texture: np.ndarray | None = None  # decoded linear texels multiplying rho_g (glTF metals)
    emission_texture: np.ndarray | None = None  # decoded linear texels multiplying the emission
    uv_scale: np.ndarray | None = None  # (2,) MTL map_Kd -s: the texture is read at uv * scale + offset
    uv_offset: np.ndarray | None = None  # (2,) MTL map_Kd -o

    @property
    def has_texture(self) -> bool:
        return self.texture_path is not None or self.texture_image is not None

    def row(self, texture_index: int, glossy_index: int = -1, emission_index: int = -1) -> np.ndarray:
        """This material as one row of the (M, lobes.N_COLS) material table.

        The indices are those of the diffuse, glossy and emission textures in the scene's
        texture table (-1: none).
        """
        r = np.zeros(L.N_COLS)
        r[L.RHO_D:L.RHO_D + 3] = self.rho_d
        has_glossy = self.glossy_model != L.GlossyModel.NONE and np.any(self.rho_g > 0)
        has_specular = self.specular_model != L.SpecularModel.NONE and np.any(self.rho_s > 0)
        if has_glossy:
            r[L.RHO_G:L.RHO_G + 3] = self.rho_g
        if has_specular:
            r[L.RHO_S:L.RHO_S + 3] = self.rho_s
        r[L.EMIT:L.EMIT + 3] = self.emission
        r[L.GLOSSY_MODEL] = float(self.glossy_model) if has_glossy else 0.0
        r[L.ALPHA_X] = self.alpha_x
        r[L.ALPHA_Y] = self.alpha_y
        r[L.PHONG_N] = self.phong_n
        r[L.SPECULAR_MODEL] = float(self.specular_model) if has_specular else 0.0
        r[L.IOR] = self.ior
        r[L.TWO_SIDED_EMIT] = 1.0 if self.two_sided else 0.0
        r[L.TEX_D] = float(texture_index)
        r[L.TEX_G] = float(glossy_index + 1) if has_glossy else 0.0  # TEX_G and TEX_E count from 1
        r[L.TEX_E] = float(emission_index + 1)
        return r


@dataclass
class MeshData:
    """A triangle soup (T triangles) with local materials."""

    vertices: np.ndarray  # (T, 3, 3) float64
    normals: np.ndarray  # (T, 3, 3) float64 per-corner shading normals
    uvs: np.ndarray  # (T, 3, 2) float64, (0, 0) = bottom-left of the image
    material: np.ndarray  # (T,) int64 index into ``materials``
    materials: list[MaterialSpec]


def face_normals(vertices: np.ndarray) -> np.ndarray:
    """(T, 3, 3) per-corner copies of each triangle's winding-order unit normal (zero if degenerate)."""
    cross = np.cross(vertices[:, 1] - vertices[:, 0], vertices[:, 2] - vertices[:, 0])
    length = np.linalg.norm(cross, axis=1, keepdims=True)
    unit = np.divide(cross, length, out=np.zeros_like(cross), where=length > 0)
    return np.repeat(unit[:, None, :], 3, axis=1)


def conserve_energy(spec: MaterialSpec, where: str) -> MaterialSpec:
    """Scale rho_d, rho_g and rho_s down by one common factor so that their sum is at most 1
    in every channel, with a warning.

    One factor for all lobes and channels keeps the material's hue and the balance of its
    lobes (a per-channel clamp would turn a grey highlight on red plastic cyan).  Reflectances
    that a texture multiplies are checked with its largest texel (per texel where the diffuse
    and glossy textures share one grid; an image file not yet read counts as 1).  For files
    from the wild (MTL, glTF) only; scene files must be right to begin with.
    """
    diffuse = spec.rho_d * (spec.texture_image if spec.texture_image is not None else 1.0)
    glossy = spec.rho_g * (spec.glossy_texture if spec.glossy_texture is not None else 1.0)
    if np.shape(diffuse) == np.shape(glossy):  # per texel (or untextured)
        total = (diffuse + glossy).reshape(-1, 3).max(axis=0) + spec.rho_s
    else:
        total = diffuse.reshape(-1, 3).max(axis=0) + glossy.reshape(-1, 3).max(axis=0) + spec.rho_s
    peak = float(np.max(total))
    if peak <= 1.0:
        return spec
    scale = 1.0 / peak
    log.warning("%s: material %s: rho_d + rho_g + rho_s = %s exceeds 1; every lobe scaled down by one factor, %.4g",
                where, spec.name, np.array2string(total, precision=4), scale)
    spec.rho_d = spec.rho_d * scale
    spec.rho_g = spec.rho_g * scale
    spec.rho_s = spec.rho_s * scale
    return spec


def default_material(name: str = "default") -> MaterialSpec:
    """Grey Lambertian used where a mesh names no (known) material."""
    return MaterialSpec(name=name, rho_d=np.full(3, 0.5))
