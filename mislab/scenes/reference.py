"""Reference images of direct illumination, with a per-pixel standard error, cached on disk.

The reference estimator is deliberately independent of the code under test (it does not use
``mislab.estimators`` nor the light/BSDF techniques of ``mislab.techniques``; only the scene's
BRDF definition ``evaluate_brdf`` and the ray tracer are shared):

* every light is handled separately and the contributions are summed (no light selection noise);
* per light, ``light_samples`` = g x g STRATIFIED uniform-area samples on the rectangle
  (jittered grid), converted to solid angle, ``p = d^2 / (A |cos theta_l|)``;
* optionally ``bsdf_samples`` = h x h stratified samples of the power-cosine BRDF lobe (around the
  mirror direction for Phong, around n for Lambertian), combined with the light samples by the
  balance heuristic written out here, ``sum_j f(w_j) / (n_L p_L(w_j) + n_B p_B(w_j))`` (Veach 1995);
  used for scenes with very glossy surfaces (veach-mis), where lobe samples have lower variance;
* ``batches`` independent replicas of all of that; the pixel value is their mean and the
  standard error their standard deviation / sqrt(batches) (stratified samples are not iid, so
  the error is estimated across replicas).

Cache (:func:`load_or_make_reference`): one folder per scene config AND reference settings,
``<root>/<type>-<scene hash>-r<settings hash>/`` (two configs of one scene with different reference
budgets no longer evict each other), holding ``reference.exr`` (radiance; emitters show their
emission), ``stderr.exr``, ``reference.png``, ``reference.npz`` (float64 image, stderr, masks) and
``meta.json`` (scene config, its hash, settings, code version, size and the SHA-256 of the npz
arrays). The entry mechanism is :mod:`mislab.cache` (shared with the trained-table cache): an
entry is written as a whole (a staging folder moved into place, :mod:`mislab.runs`), so
concurrent writers never mix two entries; the last one wins. Loading checks the parameters, the
checksum, the shapes and that every value is finite; an entry that fails (stale, truncated,
emptied, garbled, edited, wrong shape, NaN/inf) is rendered again with a one-line warning. A freshly
rendered reference with non-finite values is an error and is not cached.

Cache root (:func:`reference_root`): ``reference.root`` of the config if given (absolute, or
relative to the cache folder), else ``<cache folder>/references``; the cache folder is
``$MISLAB_CACHE_DIR``, else ``$XDG_CACHE_HOME/mislab``, else ``~/.cache/mislab`` -- never the
working directory.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from mislab import outputs
from mislab.cache import CacheEntryError, arrays_sha256, cache_folder, cache_root, check_entry, load_or_make, read_entry, write_entry
from mislab.config import ConfigError
from mislab.scenes.config import SCENES, parse_scene_config, scene_config_hash
from mislab.scenes.registry import ReferenceSettings
from mislab.techniques.bsdf import evaluate_brdf
from mislab.techniques.geometry import ShadingPoints, TriangleLights

__all__ = ["Reference", "ReferenceSettings", "render_reference", "load_or_make_reference", "load_reference",
           "save_reference", "default_reference_settings", "reference_root", "cache_folder", "entry_name",
           "ReferenceCacheError", "NonFiniteReferenceError", "REFERENCE_CODE_VERSION", "reference_settings_from_config"]

_log = logging.getLogger(__name__)

REFERENCE_CODE_VERSION = "1"
"""Bump when the reference estimator changes; cached references of another version are re-made."""


def default_reference_settings(scene_type: str) -> ReferenceSettings:
    """The default reference settings of a registered scene type (its entry's ``reference``; for the
    built-ins sized so the reference standard error is <= 5% of the RMSE of a 40-samples-per-pixel
    balance render, measured by scripts/make_references.py); ``ReferenceSettings()`` for another name."""
    return SCENES.entry(scene_type).reference if scene_type in SCENES else ReferenceSettings()


@dataclass
class Reference:
    """image: [H, W, 3] float64 radiance (shading pixels: direct illumination; emitter pixels:
    their emission); standard_error: [H, W, 3] (0 at non-shading pixels); shading_mask /
    emitter_mask: [H, W] bool; meta: the parameters it was made with; directory: cache folder."""

    image: Tensor
    standard_error: Tensor
    shading_mask: Tensor
    emitter_mask: Tensor
    meta: dict[str, Any]
    directory: Path | None = None
    seconds: float = field(default=0.0)


# --------------------------------------------------------------------------------- estimator
def _stratified(points_count: int, replicas: int, grid: int, generator: torch.Generator, dtype) -> Tensor:
    """[P, B, grid*grid, 2] jittered-grid uniforms on [0,1)^2."""
    cells = torch.arange(grid, dtype=dtype)
    i, j = torch.meshgrid(cells, cells, indexing="ij")
    base = torch.stack([i.reshape(-1), j.reshape(-1)], dim=-1)  # [g*g, 2]
    jitter = torch.rand(points_count, replicas, grid * grid, 2, generator=generator, dtype=dtype)
    return (base + jitter) / grid


def _light_density(position: Tensor, directions: Tensor, corner: Tensor, edge_u: Tensor, edge_v: Tensor) -> Tensor:
    """Solid-angle density of uniform-area sampling of one quad at directions [P, S, 3]: d^2/(A cos)
    where the ray hits the quad's emitting side, else 0."""
    cross = torch.linalg.cross(edge_u, edge_v)
    area = cross.norm()
    normal = cross / area
    denominator = (directions * normal).sum(-1)  # w . n_l, < 0 for the emitting side
    offset = corner - position  # [P, 3]
    distance = (offset * normal).sum(-1)[:, None] / torch.where(denominator < 0, denominator, -torch.ones_like(denominator))
    relative = distance[..., None] * directions - offset[:, None, :]
    u = (relative * edge_u).sum(-1) / (edge_u * edge_u).sum()
    v = (relative * edge_v).sum(-1) / (edge_v * edge_v).sum()
    hit = (denominator < 0) & (distance > 0) & (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1)
    density = distance.square() / (area * (-denominator).clamp(min=1e-300))
    return torch.where(hit, density, torch.zeros_like(density))


def _triangle_density(position: Tensor, directions: Tensor, vertex0: Tensor, edge1: Tensor, edge2: Tensor) -> Tensor:
    """Solid-angle density of uniform-area sampling of one triangle at directions [P, S, 3]: d^2/(A cos)
    where the ray hits the triangle's emitting side (normal edge1 x edge2), else 0."""
    cross = torch.linalg.cross(edge1, edge2)
    cross_sq = (cross * cross).sum()
    area = 0.5 * cross_sq.sqrt()
    normal = cross / cross_sq.sqrt()
    denominator = (directions * normal).sum(-1)
    offset = vertex0 - position
    distance = (offset * normal).sum(-1)[:, None] / torch.where(denominator < 0, denominator, -torch.ones_like(denominator))
    relative = distance[..., None] * directions - offset[:, None, :]
    u = (relative * torch.linalg.cross(edge2, cross)).sum(-1) / cross_sq  # barycentric coordinates of the hit
    v = (relative * torch.linalg.cross(cross, edge1)).sum(-1) / cross_sq
    hit = (denominator < 0) & (distance > 0) & (u >= 0) & (v >= 0) & (u + v <= 1)
    density = distance.square() / (area * (-denominator).clamp(min=1e-300))
    return torch.where(hit, density, torch.zeros_like(density))


def _lobe(points: ShadingPoints) -> tuple[Tensor, Tensor]:
    """Power-cosine lobe per point: axis [P, 3] (mirror of wo for Phong, n for Lambertian), exponent [P]."""
    normal, wo = points.normal, points.wo
    mirror = torch.nn.functional.normalize(2 * (normal * wo).sum(-1, keepdim=True) * normal - wo, dim=-1)
    glossy = points.exponent > 0
    axis = torch.where(glossy[:, None], mirror, normal)
    exponent = torch.where(glossy, points.exponent, torch.ones_like(points.exponent))
    return axis, exponent


def _lobe_density(axis: Tensor, exponent: Tensor, directions: Tensor) -> Tensor:
    cosine = (directions * axis[:, None, :]).sum(-1).clamp(min=0)
    return (exponent[:, None] + 1) / (2 * math.pi) * cosine ** exponent[:, None]


def _lobe_directions(axis: Tensor, exponent: Tensor, uniforms: Tensor) -> Tensor:
    """uniforms [P, S, 2] -> directions [P, S, 3] with density (k+1)/(2 pi) cos^k around axis."""
    cos_alpha = uniforms[..., 0] ** (1.0 / (exponent[:, None] + 1))
    sin_alpha = (1 - cos_alpha.square()).clamp(min=0).sqrt()
    phi = 2 * math.pi * uniforms[..., 1]
    helper = torch.where(axis[:, :1].abs() < 0.9, torch.tensor([1.0, 0.0, 0.0], dtype=axis.dtype),
                         torch.tensor([0.0, 1.0, 0.0], dtype=axis.dtype))
    tangent = torch.nn.functional.normalize(torch.linalg.cross(helper, axis), dim=-1)
    bitangent = torch.linalg.cross(axis, tangent)
    return (sin_alpha[..., None] * (phi.cos()[..., None] * tangent[:, None] + phi.sin()[..., None] * bitangent[:, None])
            + cos_alpha[..., None] * axis[:, None])


def _reference_chunk(scene, points: ShadingPoints, settings: ReferenceSettings, generator: torch.Generator) -> Tensor:
    """Per-replica estimates [P, B, 3] of the direct illumination of a chunk of points."""
    dtype = points.position.dtype
    lights = scene.lights.to(dtype)
    triangles = isinstance(lights, TriangleLights)  # corner, edge_u, edge_v: vertex0, edge1, edge2
    count, replicas = points.count, settings.batches
    light_grid, bsdf_grid = math.isqrt(settings.light_samples), math.isqrt(settings.bsdf_samples)
    n_light, n_bsdf = settings.light_samples, settings.bsdf_samples
    axis, exponent = _lobe(points)
    total = torch.zeros(count, replicas, 3, dtype=dtype)
    for light in range(lights.count):
        corner, edge_u, edge_v = lights.corner[light], lights.edge_u[light], lights.edge_v[light]
        uv = _stratified(count, replicas, light_grid, generator, dtype).reshape(count, -1, 2)
        if triangles:  # the area-preserving map of the stratified square onto the triangle
            root = uv[..., :1].sqrt()
            targets = corner + root * ((1 - uv[..., 1:]) * edge_u + uv[..., 1:] * edge_v)
        else:
            targets = corner + uv[..., :1] * edge_u + uv[..., 1:] * edge_v
        directions = [torch.nn.functional.normalize(targets - points.position[:, None, :], dim=-1)]
        if n_bsdf:
            lobe_uniforms = _stratified(count, replicas, bsdf_grid, generator, dtype).reshape(count, -1, 2)
            directions.append(_lobe_directions(axis, exponent, lobe_uniforms))
        directions = torch.cat(directions, dim=1)  # [P, B*(nL+nB), 3]
        density = _triangle_density if triangles else _light_density
        denominator = n_light * density(points.position, directions, corner, edge_u, edge_v)
        if n_bsdf:
            denominator = denominator + n_bsdf * _lobe_density(axis, exponent, directions)
        hit = scene.first_hit_light(points.position, points.normal, directions) == light
        cosine = (directions * points.normal[:, None, :]).sum(-1).clamp(min=0)
        f = lights.radiance[light] * evaluate_brdf(points, directions) * cosine[..., None]
        weight = torch.where(hit & (denominator > 0), 1.0 / denominator.clamp(min=1e-300), torch.zeros_like(denominator))
        contribution = f * weight[..., None]  # balance-heuristic weighted f / p per sample
        light_part = contribution[:, : replicas * n_light].reshape(count, replicas, n_light, 3).sum(2)
        if n_bsdf:
            light_part = light_part + contribution[:, replicas * n_light:].reshape(count, replicas, n_bsdf, 3).sum(2)
        total = total + light_part
    return total


def render_reference(scene, settings: ReferenceSettings | None = None, chunk_rays: int = 1 << 21,
                     progress: bool = False) -> Reference:
    """Render the reference of ``scene`` (see the module docstring); float64 throughout.

    Lambertian and glossy points are rendered in separate passes (see :class:`ReferenceSettings`).
    chunk_rays bounds memory: points are processed in chunks of about chunk_rays // (B (nL + nB)).
    """
    scene_type = scene.config.type if scene.config is not None else "scene"
    settings = settings or default_reference_settings(scene_type)
    start = time.perf_counter()
    hits = scene.shading_points(torch.float64)
    generator = torch.Generator().manual_seed(settings.seed)
    values = torch.zeros(hits.points.count, 3, dtype=torch.float64)
    stderr = torch.zeros(hits.points.count, 3, dtype=torch.float64)
    glossy = hits.points.exponent > 0
    for subset_is_glossy in (False, True):
        subset = (glossy == subset_is_glossy).nonzero(as_tuple=True)[0]
        if subset.numel() == 0:
            continue
        subset_settings = settings.for_points(subset_is_glossy)
        per_point = subset_settings.batches * (subset_settings.light_samples + subset_settings.bsdf_samples)
        chunk_points = max(1, chunk_rays // per_point)
        chunks = range(0, subset.numel(), chunk_points)
        if progress:
            from tqdm import tqdm

            label = "glossy" if subset_is_glossy else "diffuse"
            chunks = tqdm(chunks, desc=f"reference {scene_type} ({label})", unit="chunk")
        for first in chunks:
            selection = subset[first:first + chunk_points]
            replicas = _reference_chunk(scene, hits.points.index(selection), subset_settings, generator)  # [P, B, 3]
            values[selection] = replicas.mean(1)
            stderr[selection] = replicas.std(1) / math.sqrt(subset_settings.batches)
    image = hits.to_image(values, add_emission=True)
    error_image = hits.to_image(stderr)
    meta = {
        "scene": scene.config.dump() if scene.config is not None else None,
        "scene_hash": scene_config_hash(scene.config) if scene.config is not None else None,
        "settings": settings.as_dict(),
        "code_version": REFERENCE_CODE_VERSION,
        "width": hits.width,
        "height": hits.height,
    }
    return Reference(image, error_image, hits.shading_mask, hits.emitter_mask, meta,
                     seconds=time.perf_counter() - start)


# ------------------------------------------------------------------------------------ cache
class ReferenceCacheError(CacheEntryError):
    """A cache entry that cannot be used (missing, stale, damaged); the message names the reason."""


class NonFiniteReferenceError(ValueError):
    """A reference with NaN/inf values: never cached, never used."""


_ARRAYS = ("image", "standard_error", "shading_mask", "emitter_mask")


def reference_root(root: str | os.PathLike | None = None) -> Path:
    """The folder of cached references: ``root`` when absolute (``~`` expanded), ``cache_folder() / root``
    when relative, ``cache_folder() / "references"`` when None. Never relative to the working directory,
    so one config finds the same cache from any folder and never writes into a source tree."""
    return cache_root(root, "references")


def settings_hash(settings: ReferenceSettings) -> str:
    """8-hex-digit hash of the reference settings (part of the cache folder name)."""
    return hashlib.sha256(json.dumps(settings.as_dict(), sort_keys=True).encode()).hexdigest()[:8]


def entry_name(scene_config, settings: ReferenceSettings | None = None) -> str:
    """Cache folder name of a scene config and reference settings: ``<type>-<scene hash>-r<settings hash>``."""
    model = parse_scene_config(scene_config)
    settings = settings or default_reference_settings(model.type)
    return f"{model.type}-{scene_config_hash(model)}-r{settings_hash(settings)}"


def _expected_meta(scene_config, settings: ReferenceSettings) -> dict[str, Any]:
    model = parse_scene_config(scene_config)
    return {"scene_hash": scene_config_hash(model), "settings": settings.as_dict(),
            "code_version": REFERENCE_CODE_VERSION}


def _nonfinite_count(image: np.ndarray, standard_error: np.ndarray) -> int:
    return int((~np.isfinite(image)).any(-1).sum() + (~np.isfinite(standard_error)).any(-1).sum())


def load_reference(directory: str | os.PathLike, scene_config=None, settings: ReferenceSettings | None = None,
                   ) -> Reference:
    """Load and verify a cached reference; raise :class:`ReferenceCacheError` (a ValueError) naming the
    reason when it cannot be used: missing files, read/parse errors (truncated, emptied, garbled), a
    checksum that does not match the arrays (edited values), shapes that do not match its size (or the
    scene's), non-finite values, negative standard errors, and -- with ``scene_config`` (and ``settings``,
    default for its type) -- every parameter that does not match (scene hash, settings, code version)."""
    directory = Path(directory)
    meta, arrays = read_entry(directory, "reference.npz", _ARRAYS, error=ReferenceCacheError)
    expected = None
    if scene_config is not None:
        model = parse_scene_config(scene_config)
        settings = settings or default_reference_settings(model.type)
        expected = _expected_meta(model, settings)
    check_entry(directory, meta, arrays, expected, error=ReferenceCacheError)
    height, width = meta.get("height"), meta.get("width")
    if scene_config is not None:
        height, width = model.options.height, model.options.width
    shapes = {"image": (height, width, 3), "standard_error": (height, width, 3), "shading_mask": (height, width),
              "emitter_mask": (height, width)}
    wrong = [f"{name} {arrays[name].shape} != {shape}" for name, shape in shapes.items() if arrays[name].shape != shape]
    if wrong:
        raise ReferenceCacheError("wrong shape: " + ", ".join(wrong))
    nonfinite = _nonfinite_count(arrays["image"], arrays["standard_error"])
    if nonfinite:
        raise ReferenceCacheError(f"{nonfinite} pixels hold NaN/inf")
    if (arrays["standard_error"] < 0).any():
        raise ReferenceCacheError("negative standard errors")
    return Reference(torch.from_numpy(arrays["image"]), torch.from_numpy(arrays["standard_error"]),
                     torch.from_numpy(arrays["shading_mask"]), torch.from_numpy(arrays["emitter_mask"]), meta,
                     directory)


def save_reference(reference: Reference, directory: str | os.PathLike) -> Path:
    """Write reference.exr, stderr.exr, reference.png, reference.npz and meta.json (with the arrays'
    SHA-256) as ONE entry: into a staging folder moved onto ``directory`` when complete (the last of
    concurrent writers wins, with a complete entry). Raises :class:`NonFiniteReferenceError` (nothing
    written) when the image or standard error holds NaN/inf."""
    directory = Path(directory)
    arrays = dict(image=reference.image.numpy(), standard_error=reference.standard_error.numpy(),
                  shading_mask=reference.shading_mask.numpy(), emitter_mask=reference.emitter_mask.numpy())
    nonfinite = _nonfinite_count(arrays["image"], arrays["standard_error"])
    if nonfinite:
        scene = (reference.meta.get("scene") or {}).get("type", "scene")
        raise NonFiniteReferenceError(f"reference of {scene}: {nonfinite} pixels hold NaN/inf; not cached")

    def previews(folder: Path) -> None:
        outputs.write_exr(folder / "reference.exr", reference.image, comment=json.dumps(reference.meta["settings"]))
        outputs.write_exr(folder / "stderr.exr", reference.standard_error)
        outputs.write_png(folder / "reference.png", reference.image)

    meta = write_entry(directory, dict(reference.meta, seconds=reference.seconds), "reference.npz", arrays, previews)
    reference.meta = meta
    reference.directory = directory
    return directory


def load_or_make_reference(scene_config, settings: ReferenceSettings | None = None,
                           root: str | os.PathLike | None = None, force: bool = False, progress: bool = False,
                           workers: int | None = None) -> Reference:
    """The reference of ``scene_config`` from ``reference_root(root) / entry_name(...)``, rendered (and
    cached) when missing, when it fails :func:`load_reference` (stale parameters or a damaged entry:
    one-line warning), or with ``force``.

    settings: default :func:`default_reference_settings` of the scene type. root: see
    :func:`reference_root`. workers: ray-tracing processes (default: the scene default, 2).
    Raises :class:`NonFiniteReferenceError` when the rendered reference holds NaN/inf.
    """
    from mislab.scenes.scene import DEFAULT_WORKERS, build_scene

    model = parse_scene_config(scene_config)
    settings = settings or default_reference_settings(model.type)
    directory = reference_root(root) / entry_name(model, settings)

    def make() -> Reference:
        scene = build_scene(model, workers=workers or DEFAULT_WORKERS)
        try:
            reference = render_reference(scene, settings, progress=progress)
        finally:
            scene.close()
        save_reference(reference, directory)
        return reference

    return load_or_make(directory, lambda folder: load_reference(folder, model, settings), make,
                        "reference cache", "rendering it again", _log, force=force)


def reference_settings_from_config(block: dict[str, Any], path: str = "reference"
                                   ) -> tuple[ReferenceSettings | None, str | None]:
    """``(settings, root)`` of the ``reference`` block of an experiment config.

    Keys: optional ``light_samples``, ``bsdf_samples``, ``batches``, ``glossy_batches``, ``seed``
    (:class:`ReferenceSettings`; None when no key is given: the scene type's default) and ``root``
    (the cache folder, :func:`reference_root`). ConfigError naming ``<path>.<key>`` otherwise.
    """
    options = dict(block)
    root = options.pop("root", None)
    if root is not None and not isinstance(root, str):
        raise ConfigError(f"config: key '{path}.root': expected a folder name, got {root!r}")
    known = [item.name for item in dataclasses.fields(ReferenceSettings)]
    for key, value in options.items():
        if key not in known:
            raise ConfigError(f"config: key '{path}.{key}': unknown key; known: root, {', '.join(known)}")
        if value is None and key == "glossy_batches":
            continue
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config: key '{path}.{key}': expected an integer, got {value!r}")
    try:
        settings = ReferenceSettings(**options) if options else None
    except ValueError as error:  # messages start with the field name
        key, _, message = str(error).partition(": ")
        raise ConfigError(f"config: key '{path}.{key}': {message}") from None
    return settings, root
