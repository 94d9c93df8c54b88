"""Procedural direct-illumination scenes (paper Sec. 8): geometry, embree ray queries, camera,
the integrand assembly and references.

Scene types are registered in :data:`SCENES` (:mod:`mislab.scenes.registry`); the built-ins live in
:mod:`mislab.scenes.procedural`, one module per scene. Main entry points (imported lazily so the
ray-tracing helper processes stay light)::

    from mislab.scenes import build_scene, sample_direct_illumination, load_or_make_reference
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Scene": "mislab.scenes.scene",
    "PrimaryHits": "mislab.scenes.scene",
    "build_scene": "mislab.scenes.scene",
    "default_ray_workers": "mislab.scenes.scene",
    "SCENES": "mislab.scenes.config",          # via config: the registry with the built-ins registered
    "SceneConfig": "mislab.scenes.config",
    "SceneType": "mislab.scenes.registry",
    "SceneOptions": "mislab.scenes.registry",
    "ReferenceSettings": "mislab.scenes.registry",
    "SceneDescription": "mislab.scenes.description",
    "parse_scene_config": "mislab.scenes.config",
    "scene_config_hash": "mislab.scenes.config",
    "SCENE_TYPES": "mislab.scenes.config",
    "sample_direct_illumination": "mislab.scenes.integrand",
    "sample_per_light_problems": "mislab.scenes.integrand",
    "evaluate_direct_integrand": "mislab.scenes.integrand",
    "make_scene_techniques": "mislab.scenes.integrand",
    "make_per_light_techniques": "mislab.scenes.integrand",
    "quad_irradiance": "mislab.scenes.closed_form",
    "quad_over_floor_radiance": "mislab.scenes.closed_form",
    "render_reference": "mislab.scenes.reference",
    "load_or_make_reference": "mislab.scenes.reference",
    "RayTracer": "mislab.scenes.tracing",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'mislab.scenes' has no attribute {name!r}")
