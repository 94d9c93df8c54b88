"""The one place where experiments call scenes (:mod:`mislab.scenes`) and techniques
(:mod:`mislab.techniques.registry`): a thin adapter so the runner reads as the paper's pipeline.

Shapes: P shading points (one per non-emitter pixel hit by the primary ray), H x W image,
K iterations, M = sum(counts) samples per iteration, N techniques, C = 3 colour channels,
L lights (per-light problems, Veach scene).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor


@dataclass
class View:
    """Everything the runner needs from a scene's camera pass.

    points: the ShadingPoints of the P evaluated pixels; pixel_index: [P] flat indices into H*W;
    emitter: [H, W, 3] radiance seen directly (emitters, background), added to every estimate;
    valid: [H, W] bool, the pixels entering the error metrics (shading points, not emitters).
    """

    points: Any
    pixel_index: Tensor
    emitter: Tensor
    valid: Tensor
    height: int
    width: int


def build_scene(scene_config: dict[str, Any], workers: int | None = None):
    """Build the scene from its config block (``mislab.scenes.build_scene``); ``workers`` ray-tracing
    processes (default ``$MISLAB_RAY_WORKERS`` or 2)."""
    from mislab.scenes import build_scene as _build

    return _build(scene_config, workers=workers)


def validate_scene_config(scene_config: dict[str, Any]) -> int:
    """Validate the scene block without building it (ConfigError naming the key); returns its light count."""
    from mislab.scenes import parse_scene_config

    return parse_scene_config(scene_config).count_lights()


def view(scene, dtype: torch.dtype) -> View:
    """Primary rays through the pixel centres -> shading points (``Scene.shading_points``)."""
    hits = scene.shading_points(dtype=dtype)
    return View(points=hits.points, pixel_index=torch.as_tensor(hits.pixel_index).long(),
                emitter=torch.as_tensor(hits.emission, dtype=torch.float64),
                valid=torch.as_tensor(hits.shading_mask).bool(), height=int(hits.height), width=int(hits.width))


def reference(scene_config: dict[str, Any], reference_config: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """(reference [H, W, 3], per-pixel standard error [H, W, 3]), cached (mislab.scenes.reference.reference_root).

    reference_config: optional ``light_samples``, ``bsdf_samples``, ``batches``, ``seed`` (the
    reference estimator's budget; default per scene type) and ``root`` (cache folder).
    """
    from mislab.scenes.reference import ReferenceSettings, load_or_make_reference

    options = dict(reference_config)
    root = options.pop("root", None)
    settings = ReferenceSettings(**options) if options else None
    result = load_or_make_reference(scene_config, settings, root=root, progress=True)
    return (result.image.numpy().astype(np.float64), result.standard_error.numpy().astype(np.float64))


def validate_reference_config(reference_config: dict[str, Any]) -> None:
    """Check the reference block (ConfigError naming the key ``reference.<key>``)."""
    import dataclasses

    from mislab.config import ConfigError
    from mislab.scenes.reference import ReferenceSettings

    options = dict(reference_config)
    root = options.pop("root", None)
    if root is not None and not isinstance(root, str):
        raise ConfigError(f"config: key 'reference.root': expected a folder name, got {root!r}")
    known = [field.name for field in dataclasses.fields(ReferenceSettings)]
    for key, value in options.items():
        if key not in known:
            raise ConfigError(f"config: key 'reference.{key}': unknown key; known: root, {', '.join(known)}")
        if value is None and key == "glossy_batches":
            continue
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config: key 'reference.{key}': expected an integer, got {value!r}")
    try:
        ReferenceSettings(**options)
    except ValueError as error:  # messages start with the field name
        key, _, message = str(error).partition(": ")
        raise ConfigError(f"config: key 'reference.{key}': {message}") from None


def make_techniques(specs: list[dict[str, Any]], scene, generator: torch.Generator, per_light: bool = False,
                    dtype: torch.dtype = torch.float64) -> list[Any]:
    """Instantiate technique specs for the scene (``mislab.scenes.make_scene_techniques``).

    Returns N techniques, or with ``per_light`` L lists of N (light l's problem: a ``light`` spec
    becomes ``single-light`` l).
    """
    from mislab.scenes import make_scene_techniques

    return make_scene_techniques(scene, [dict(spec) for spec in specs], generator, per_light=per_light, dtype=dtype)


def sample(scene, points, techniques: list[Any], counts: list[int], iterations: int, generator: torch.Generator,
           per_light: bool, block_samples: int = 32768) -> tuple[Tensor, Tensor]:
    """Draw ``iterations`` iterations at the points -> (f [P(, L), k, M, 3], pdf [P(, L), k, M, N]).

    The pixels are drawn in blocks of about ``block_samples`` samples, on ``scene.tracer.workers`` threads."""
    from mislab.scenes.integrand import sample_direct_illumination

    f, pdf, _ = sample_direct_illumination(scene, points, techniques, counts, iterations, generator,
                                           per_light=per_light, block_samples=block_samples)
    return f, pdf


def write_exr(path: Path, image: np.ndarray) -> None:
    from mislab import imageio

    imageio.write_exr(path, np.asarray(image, dtype=np.float32))


def write_png(path: Path, image: np.ndarray, exposure: float | None = None) -> None:
    """PNG preview; pass the reference's ``exposure`` so all images of a run share one tone mapping."""
    from mislab import imageio

    imageio.write_png(path, np.asarray(image, dtype=np.float32), exposure=exposure)


def exposure_of(image: np.ndarray) -> float:
    """Exposure mapping the 99th percentile of the positive pixels to 1 (imageio's default rule)."""
    positive = np.asarray(image)[np.asarray(image) > 0]
    level = float(np.percentile(positive, 99)) if positive.size else 1.0
    return 1.0 / level if level > 0 else 1.0


def validate_technique_spec(spec: dict[str, Any], light_count: int | None = None, source: str = "technique") -> None:
    """Check one technique spec without building the scene (ConfigError naming ``source``): its keys,
    and with ``light_count`` (the scene config's lights) a ``single-light`` spec's light index."""
    import mislab.techniques.registry as registry

    registry.parse_technique_spec(dict(spec), source)
    if light_count is not None:
        registry.check_light_index(dict(spec), light_count, source)
