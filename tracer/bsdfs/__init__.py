"""BSDF lobe models, each a module of numba device functions in the local frame (normal +z).

Every lobe module provides ``eval`` (the BSDF value, without the cosine),
``pdf`` (solid-angle density of its own ``sample``) and ``sample``.  Reflection
lobes return 0 whenever ``wo.z <= 0`` or ``wi.z <= 0``; ``sample`` returns
``(wi, weight, pdf)`` where ``weight = f * cos(wi) / pdf`` divided by the lobe's
reflectance (a scalar, so RGB lobes share it) and a failed sample has weight 0.
Material-level dispatch lives in ``tracer.bsdf``.
"""
