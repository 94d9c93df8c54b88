"""References (mislab.scenes.reference): correctness against Lambert's formula, standard errors, cache."""

from __future__ import annotations

import json
import math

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
    save_reference,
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


# ------------------------------------------------------------------------------- the cache heals itself
SMALL = dict(TINY, width=8, height=6)
SMALL_SETTINGS = ReferenceSettings(light_samples=4, batches=2)


def _rewrite_npz(directory, change, update_checksum):
    """Rewrite reference.npz as a VALID file with changed arrays (optionally with a matching checksum)."""
    from mislab.scenes.reference import arrays_sha256

    with np.load(directory / "reference.npz") as data:
        arrays = {name: data[name] for name in data.files}
    change(arrays)
    np.savez(directory / "reference.npz", **arrays)
    if update_checksum:
        meta = json.loads((directory / "meta.json").read_text())
        meta["arrays_sha256"] = arrays_sha256(arrays)
        (directory / "meta.json").write_text(json.dumps(meta))


def _set(arrays, name, value):
    arrays[name] = value


def _nan_pixel(arrays):
    arrays["image"] = arrays["image"].copy()
    arrays["image"][2, 3, 1] = np.nan


def _garble(path, seed=0):
    size = path.stat().st_size
    path.write_bytes(np.random.default_rng(seed).integers(0, 256, size, dtype=np.uint8).tobytes())


def _flip_middle(path):
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 16] = bytes(255 - b for b in data[middle:middle + 16])
    path.write_bytes(bytes(data))


DAMAGE = {
    "truncated": lambda d: (d / "reference.npz").write_bytes((d / "reference.npz").read_bytes()[:300]),
    "emptied": lambda d: (d / "reference.npz").write_bytes(b""),
    "garbled": lambda d: _garble(d / "reference.npz"),
    "bytes-flipped": lambda d: _flip_middle(d / "reference.npz"),
    "npz-deleted": lambda d: (d / "reference.npz").unlink(),
    "doubled-values": lambda d: _rewrite_npz(d, lambda a: _set(a, "image", 2 * a["image"]), update_checksum=False),
    "array-missing": lambda d: _rewrite_npz(d, lambda a: a.pop("standard_error"), update_checksum=False),
    "nan-pixel": lambda d: _rewrite_npz(d, _nan_pixel, update_checksum=True),
    "wrong-shape": lambda d: _rewrite_npz(d, lambda a: [_set(a, n, np.concatenate([a[n], a[n][:1]])) for n in list(a)],
                                          update_checksum=True),
    "meta-garbled": lambda d: (d / "meta.json").write_text('{"scene_hash": '),
    "meta-without-checksum": lambda d: (d / "meta.json").write_text(json.dumps(
        {k: v for k, v in json.loads((d / "meta.json").read_text()).items() if k != "arrays_sha256"})),
}


@pytest.fixture()
def counted_renders(monkeypatch):
    import mislab.scenes.reference as module

    calls = []
    real = module.render_reference

    def counting(*args, **kwargs):
        calls.append(args[1] if len(args) > 1 else kwargs.get("settings"))
        return real(*args, **kwargs)

    monkeypatch.setattr(module, "render_reference", counting)
    return calls


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_damaged_cache_entry_is_rendered_again_with_one_warning(tmp_path, caplog, counted_renders, damage):
    """Before: BadZipFile / EOFError / KeyError on every later run, NaN pixels passed to the charts, a wrong
    shape failed forever, doubled values were used silently (relative bias -0.5)."""
    first = load_or_make_reference(SMALL, SMALL_SETTINGS, root=tmp_path, workers=1)
    directory = first.directory
    DAMAGE[damage](directory)
    caplog.clear()
    with caplog.at_level("WARNING", logger="mislab"):
        healed = load_or_make_reference(SMALL, SMALL_SETTINGS, root=tmp_path, workers=1)
    warnings = [r for r in caplog.records if r.name.startswith("mislab")]
    assert len(warnings) == 1 and "\n" not in warnings[0].getMessage(), [r.getMessage() for r in warnings]
    assert str(directory) in warnings[0].getMessage() and "rendering it again" in warnings[0].getMessage()
    assert len(counted_renders) == 2
    assert torch.equal(healed.image, first.image) and torch.equal(healed.standard_error, first.standard_error)
    caplog.clear()
    again = load_or_make_reference(SMALL, SMALL_SETTINGS, root=tmp_path, workers=1)     # healed on disk
    assert torch.equal(again.image, first.image) and len(counted_renders) == 2 and not caplog.records
    assert sorted(p.name for p in tmp_path.iterdir()) == [directory.name]            # no staging left


def test_load_reference_rejects_edited_values_nan_and_shape(tmp_path):
    from mislab.scenes.reference import ReferenceCacheError

    directory = load_or_make_reference(SMALL, SMALL_SETTINGS, root=tmp_path, workers=1).directory
    for damage, reason in (("doubled-values", "checksum"), ("nan-pixel", "NaN/inf"), ("wrong-shape", "wrong shape")):
        saved = {name: (directory / name).read_bytes() for name in ("meta.json", "reference.npz")}
        DAMAGE[damage](directory)
        with pytest.raises(ReferenceCacheError, match=reason):
            load_reference(directory, SMALL, SMALL_SETTINGS)
        for name, data in saved.items():
            (directory / name).write_bytes(data)
    load_reference(directory, SMALL, SMALL_SETTINGS)


def test_cache_folder_names_include_the_reference_settings(tmp_path, counted_renders):
    """Before: one folder per scene, so two configs of one scene with different reference budgets
    evicted each other on every run (4 renders for A, B, A, B); now 2."""
    other = ReferenceSettings(light_samples=9, batches=2)
    folders = {load_or_make_reference(SMALL, settings, root=tmp_path, workers=1).directory
               for settings in (SMALL_SETTINGS, other, SMALL_SETTINGS, other)}
    assert len(counted_renders) == 2 and len(folders) == 2
    assert all(folder.name.startswith("quad-over-floor-") for folder in folders)


def test_non_finite_fresh_reference_is_an_error_and_not_cached(tmp_path, monkeypatch):
    import mislab.scenes.reference as module
    from mislab.scenes.reference import NonFiniteReferenceError

    real = module.render_reference

    def broken(*args, **kwargs):
        reference = real(*args, **kwargs)
        reference.image[1, 1, 0] = float("inf")
        return reference

    monkeypatch.setattr(module, "render_reference", broken)
    with pytest.raises(NonFiniteReferenceError, match="1 pixels hold NaN/inf; not cached"):
        load_or_make_reference(SMALL, SMALL_SETTINGS, root=tmp_path, workers=1)
    assert list(tmp_path.iterdir()) == []


def _write_scaled(base, directory, scale, times):
    reference = type(base)(base.image * scale, base.standard_error * scale + scale, base.shading_mask,
                           base.emitter_mask, dict(base.meta))
    for _ in range(times):
        save_reference(reference, directory)


def _scale_of(loaded, base) -> float:
    """The writer's scale of a loaded entry, checked to be the same for the image and the standard error."""
    lit = base.image > 0
    scale = float((loaded.image[lit] / base.image[lit]).mean())
    expected = base.standard_error if scale == 1 else base.standard_error * scale + scale
    return scale if torch.allclose(loaded.standard_error, expected) else math.nan


@pytest.mark.skipif("fork" not in __import__("multiprocessing").get_all_start_methods(), reason="needs fork")
def test_concurrent_writers_leave_one_complete_entry(tmp_path):
    """Four processes each write their own reference to ONE entry five times while this process
    loads it: every load succeeds and is one writer's image with the SAME writer's standard error,
    and the final entry is complete and verified. (Measured with the files written one by one into
    the entry instead: about half of the concurrent loads failed the checksum and the final entry
    was sometimes a mix of two writers.)"""
    import multiprocessing

    base = load_or_make_reference(SMALL, SMALL_SETTINGS, root=tmp_path, workers=1)
    directory = base.directory
    context = multiprocessing.get_context("fork")
    writers = [context.Process(target=_write_scaled, args=(base, directory, float(i + 2), 5)) for i in range(4)]
    for writer in writers:
        writer.start()
    scales = []
    while any(writer.is_alive() for writer in writers):
        scales.append(_scale_of(load_reference(directory), base))
    for writer in writers:
        writer.join()
    assert [writer.exitcode for writer in writers] == [0, 0, 0, 0]
    assert scales and set(scales) <= {1.0, 2.0, 3.0, 4.0, 5.0}, scales
    assert _scale_of(load_reference(directory, SMALL, SMALL_SETTINGS), base) in (2.0, 3.0, 4.0, 5.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == [directory.name]


def test_cache_root_default_environment_and_config(tmp_path, monkeypatch, private_cache_folder):
    """One documented default that does not depend on the working directory (before: ./references)."""
    from mislab.scenes.reference import cache_folder, reference_root

    assert reference_root() == private_cache_folder / "references"          # tests never use ~/.cache
    monkeypatch.delenv("MISLAB_CACHE_DIR")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.chdir(tmp_path)
    assert reference_root() == tmp_path / "home" / ".cache" / "mislab" / "references"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_folder() == tmp_path / "xdg" / "mislab"
    monkeypatch.setenv("MISLAB_CACHE_DIR", str(tmp_path / "env"))
    assert reference_root() == tmp_path / "env" / "references"
    assert reference_root("table1-refs") == tmp_path / "env" / "table1-refs"  # relative: inside the cache folder
    assert reference_root(tmp_path / "abs") == tmp_path / "abs"
    monkeypatch.chdir(tmp_path / "..")
    assert reference_root("table1-refs") == tmp_path / "env" / "table1-refs"  # the same from any folder


def test_cache_files_have_the_umask_permissions(tmp_path):
    import os
    import stat

    previous = os.umask(0o022)
    try:
        directory = load_or_make_reference(SMALL, SMALL_SETTINGS, root=tmp_path, workers=1).directory
    finally:
        os.umask(previous)
    assert stat.S_IMODE(directory.stat().st_mode) == 0o755
    for path in directory.iterdir():
        assert stat.S_IMODE(path.stat().st_mode) == 0o644, path
