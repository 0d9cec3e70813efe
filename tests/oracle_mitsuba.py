"""Independent oracle: the same scene rendered by Mitsuba 3 (docs/design.md, section 1).

The conversion lives in :mod:`app.measure.mitsuba_scene` (``pic speed --compare mitsuba`` uses it
too); its docstring states the conventions that make the two renderers compute the same
integral.  This module keeps the names the oracle tests import.
"""
from app.measure.mitsuba_scene import (  # noqa: F401 - re-exported for the tests
    ENV_UPSAMPLE,
    LLVM_SEARCH_DIRS,
    MIN_LLVM_MAJOR,
    PREFERRED_VARIANTS,
    OracleUnsupported,
    _blend,
    _check_scene,
    _rgb,
    find_libllvm,
    ggx_g2_gap,
    import_mitsuba,
    material_bsdf,
    mitsuba_env_texels,
    mitsuba_scene_dict,
    render_mitsuba,
)
