"""Per-corner attribute interpolation at a hit and the shading frame, shared by the shading and
G-buffer kernels (so both see the same normal, texture coordinates and tangent)."""
from numba import njit

from . import lobes as L
from .frame import make_frame, tangent_frame


@njit(cache=True, inline="always")
def interpolate3(corners, prim, bw, bu, bv):
    """bw * c0 + bu * c1 + bv * c2 of ``corners[prim]`` ((T, 3, 3) array), as a 3-tuple."""
    return (bw * corners[prim, 0, 0] + bu * corners[prim, 1, 0] + bv * corners[prim, 2, 0],
            bw * corners[prim, 0, 1] + bu * corners[prim, 1, 1] + bv * corners[prim, 2, 1],
            bw * corners[prim, 0, 2] + bu * corners[prim, 1, 2] + bv * corners[prim, 2, 2])


@njit(cache=True, inline="always")
def interpolate2(corners, prim, bw, bu, bv):
    """The same for (T, 3, 2) attributes such as texture coordinates."""
    return (bw * corners[prim, 0, 0] + bu * corners[prim, 1, 0] + bv * corners[prim, 2, 0],
            bw * corners[prim, 0, 1] + bu * corners[prim, 1, 1] + bv * corners[prim, 2, 1])


@njit(cache=True, _nrt=False)
def triangle_tangent(tri_vertices, tri_uvs, tri_geo_normal, prim):
    """Tangent direction (not normalised) of triangle ``prim`` for anisotropic lobes.

    * With usable texture coordinates: dp/du, the direction in which u grows across the
      triangle (pbrt's dpdu), so brushing follows the uv parameterisation.
    * Otherwise (no uvs, or uvs of zero area in uv space): the world axis x, y or z least aligned
      with the triangle's geometric normal (ties go to the first of x, y, z).  A cylinder
      along y without uvs is brushed along y; a floor (normal y) along x.

    Callers project it onto the shading normal's plane (``frame.tangent_frame``).
    """
    p0x = tri_vertices[prim, 0, 0]
    p0y = tri_vertices[prim, 0, 1]
    p0z = tri_vertices[prim, 0, 2]
    e1x = tri_vertices[prim, 1, 0] - p0x
    e1y = tri_vertices[prim, 1, 1] - p0y
    e1z = tri_vertices[prim, 1, 2] - p0z
    e2x = tri_vertices[prim, 2, 0] - p0x
    e2y = tri_vertices[prim, 2, 1] - p0y
    e2z = tri_vertices[prim, 2, 2] - p0z
    du1 = tri_uvs[prim, 1, 0] - tri_uvs[prim, 0, 0]
    dv1 = tri_uvs[prim, 1, 1] - tri_uvs[prim, 0, 1]
    du2 = tri_uvs[prim, 2, 0] - tri_uvs[prim, 0, 0]
    dv2 = tri_uvs[prim, 2, 1] - tri_uvs[prim, 0, 1]
    det = du1 * dv2 - du2 * dv1
    gx = tri_geo_normal[prim, 0]
    gy = tri_geo_normal[prim, 1]
    gz = tri_geo_normal[prim, 2]
    if det != 0.0:
        inv = 1.0 / det
        tx = (dv2 * e1x - dv1 * e2x) * inv
        ty = (dv2 * e1y - dv1 * e2y) * inv
        tz = (dv2 * e1z - dv1 * e2z) * inv
        tt = tx * tx + ty * ty + tz * tz
        tn = tx * gx + ty * gy + tz * gz
        # Finite and not along the normal (a triangle seen edge-on in uv space gives tt = inf).
        if tt > 0.0 and tt < 1e300 and tt - tn * tn > 1e-12 * tt:
            return tx, ty, tz
    ax = abs(gx)
    ay = abs(gy)
    az = abs(gz)
    if ax <= ay and ax <= az:
        return 1.0, 0.0, 0.0
    if ay <= az:
        return 0.0, 1.0, 0.0
    return 0.0, 0.0, 1.0


@njit(cache=True, inline="always")
def is_anisotropic(materials, m):
    """True when material ``m``'s glossy lobe is an anisotropic Ward or GGX lobe."""
    model = materials[m, L.GLOSSY_MODEL]
    return (model == L.WARD or model == L.GGX) and materials[m, L.ALPHA_X] != materials[m, L.ALPHA_Y]


@njit(cache=True, _nrt=False, inline="always")
def shading_frame(materials, m, n, tri_vertices, tri_uvs, tri_geo_normal, prim):
    """``(t, b)`` completing the unit shading normal ``n`` at a hit on triangle ``prim``.

    Anisotropic lobes take ``t`` from :func:`triangle_tangent` projected onto the tangent plane
    (alpha_x along it); isotropic materials, whose lobes do not depend on the tangent, use
    ``frame.make_frame``.  The shading kernel and the G-buffer both call this.
    """
    if is_anisotropic(materials, m):
        return tangent_frame(n, triangle_tangent(tri_vertices, tri_uvs, tri_geo_normal, prim))
    return make_frame(n)
