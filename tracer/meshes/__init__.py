"""Mesh files: Wavefront OBJ + MTL (``obj``) and glTF 2.0 .gltf/.glb (``gltf``), read through trimesh.

Both loaders return a :class:`MeshData`: a triangle soup with per-corner
normals and uvs, a local material index per triangle and a list of
:class:`MaterialSpec` (the lobe parameters of ``tracer.lobes``).  The mapping
from each file format's material model to our lobes is documented in
``assets/README.md``; in short:

* MTL written by Blender: read back as Blender's importer does (Kd base colour, Ns ->
  roughness 1 - sqrt(Ns / 1000), Ks specular level, Ka metallic for illum 3/5/8) into the
  glTF lobes below.  Other MTL: Kd -> rho_d, Ks + Ns -> Phong glossy, illum 3/5/8 -> a metal
  reflecting Ks (a mirror only for high or absent Ns, else GGX), illum 4/6/7/9 -> smooth
  dielectric (ior = Ni, tint = Tf), Ke -> emission, map_Kd -> diffuse texture (multiplied by
  Kd when given, -s/-o applied to the uvs).
* glTF metallic-roughness -> Lambert + GGX, alpha = roughness^2, metallic and base colour
  per texel (baked diffuse and glossy textures), emission texture per texel.

Files from the wild often break energy conservation; :func:`conserve_energy`
scales their lobes down by one common factor to a largest channel sum of 1 and logs a warning.
UVs use one convention: (0, 0) is the bottom-left of the image.
"""
from __future__ import annotations

from pathlib import Path

from ..errors import SceneError
from .gltf import load_gltf
from .materials import MaterialSpec, MeshData, face_normals
from .obj import load_obj, read_mtl

__all__ = ["MaterialSpec", "MeshData", "face_normals", "load_gltf", "load_mesh", "load_obj", "read_mtl"]


def load_mesh(path: Path, where: str) -> MeshData:
    """Load an .obj, .gltf or .glb file; ``where`` names the referring file and field for errors."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"{where}: file not found: {path}")
    suffix = path.suffix.lower()
    if suffix == ".obj":
        return load_obj(path)
    if suffix in (".gltf", ".glb"):
        return load_gltf(path)
    raise SceneError(f"{where}: unsupported mesh format {path.suffix!r} (expected .obj, .gltf or .glb)")
