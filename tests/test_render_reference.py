"""References (mislab.scenes.reference): correctness against Lambert's formula, standard errors, cache."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from mislab.imageio import read_exr
from mislab.scenes import build_scene
from mislab.scenes.closed_form import quad_over_floor_radiance
from mislab.scenes.reference import (
    ReferenceSettings,
    load_or_make_reference,
    load_reference,
    render_reference,
)

TINY = {"type": "quad-over-floor", "width": 20, "height": 15, "tilt": 30.0}


def test_reference_matches_closed_form_within_its_standard_error():
    """64 replicas: per-pixel t-values (63 dof) below 4.5 at all ~190 pixels (Bonferroni ~1e-3),
    pooled error within 4.5 pooled standard errors; validates the reported standard error too."""
    scene = build_scene(TINY, workers=1)
    reference = render_reference(scene, ReferenceSettings(light_samples=4, batches=64))
    hits = scene.shading_points()
    exact = hits.to_image(quad_over_floor_radiance(scene, hits.points))
    lit = hits.shading_mask & (reference.standard_error[..., 0] > 0)
    assert int(lit.sum()) > 100
    error = (reference.image - exact)[lit][:, 0]
    standard_error = reference.standard_error[lit][:, 0]
    assert float((error / standard_error).abs().max()) < 4.5
    assert abs(float(error.sum() / standard_error.square().sum().sqrt())) < 4.5
    # Unlit shading pixels (behind the tilted light) are exactly 0 with 0 error.
    dark = hits.shading_mask & ~lit
    assert torch.equal(reference.image[dark], torch.zeros_like(reference.image[dark]))
    # Emitter pixels show the emission, are not shading pixels.
    assert not bool((reference.shading_mask & reference.emitter_mask).any())
    scene.close()


def test_reference_settings_validation():
    with pytest.raises(ValueError, match="light_samples"):
        ReferenceSettings(light_samples=10)
    with pytest.raises(ValueError, match="bsdf_samples"):
        ReferenceSettings(bsdf_samples=3)
    with pytest.raises(ValueError, match="batches"):
        ReferenceSettings(batches=1)


def test_reference_cache_round_trip_and_mismatch(tmp_path):
    settings = ReferenceSettings(light_samples=4, batches=2)
    config = dict(TINY, width=8, height=6)
    first = load_or_make_reference(config, settings, root=tmp_path, workers=1)
    directory = first.directory
    assert directory is not None and directory.parent == tmp_path
    for name in ("reference.exr", "stderr.exr", "reference.npz", "meta.json", "reference.png"):
        assert (directory / name).is_file()
    assert np.allclose(read_exr(directory / "reference.exr"), first.image.numpy().astype(np.float32))
    meta = json.loads((directory / "meta.json").read_text())
    assert meta["settings"] == settings.as_dict() and meta["scene"]["width"] == 8
    # Same parameters: loaded from disk, identical values.
    again = load_or_make_reference(config, settings, root=tmp_path, workers=1)
    assert torch.equal(again.image, first.image) and again.meta["seconds"] == first.seconds
    # Different sample count or different scene parameters: detected.
    with pytest.raises(ValueError, match="settings"):
        load_reference(directory, config, ReferenceSettings(light_samples=16, batches=2))
    with pytest.raises(ValueError, match="scene_hash"):
        load_reference(directory, dict(config, tilt=10.0), settings)
    # A stale code version is detected and re-made on demand.
    meta["code_version"] = "0"
    (directory / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="code_version"):
        load_reference(directory, config, settings)
    remade = load_or_make_reference(config, settings, root=tmp_path, workers=1)
    assert remade.meta["code_version"] != "0"
    assert json.loads((directory / "meta.json").read_text())["code_version"] == remade.meta["code_version"]
    with pytest.raises(ValueError, match="directory"):
        load_reference(tmp_path / "missing")


def test_glossy_light_plus_lobe_path_agrees_with_light_only():
    """On a Phong floor (exponent 30) the light + lobe balance-heuristic reference and a light-only
    reference (independent random numbers) agree within their combined standard errors."""
    scene = build_scene(dict(TINY, tilt=0.0, light_height=0.6), workers=1)
    scene.exponent[:] = 30.0  # the floor becomes glossy
    light_only = render_reference(scene, ReferenceSettings(light_samples=16, batches=32, seed=1))
    mixed = render_reference(scene, ReferenceSettings(light_samples=4, bsdf_samples=16, batches=8,
                                                      glossy_batches=32, seed=2))
    assert mixed.meta["settings"]["glossy_batches"] == 32
    both = light_only.shading_mask & (light_only.standard_error[..., 0] > 0) & (mixed.standard_error[..., 0] > 0)
    assert int(both.sum()) > 100
    difference = (mixed.image - light_only.image)[both][:, 0]
    combined = (mixed.standard_error.square() + light_only.standard_error.square()).sqrt()[both][:, 0]
    assert float((difference / combined).abs().max()) < 4.5
    assert abs(float(difference.sum() / combined.square().sum().sqrt())) < 4.5
    scene.close()
