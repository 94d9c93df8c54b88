"""The compiled render path (mislab.scenes.kernel, mislab.techniques.kernels) against the torch reference.

* the same uniforms give the same directions, every technique's pdf and f as the torch path (to rounding);
* at arbitrary directions (uniform on the sphere, and aimed at the lights' edges) every technique's
  compiled pdf equals its torch ``pdf``, and the compiled f equals ``evaluate_direct_integrand``
  (also per light, as in per-light problems);
* the compiled path is taken only when every technique declares a compiled form; subclasses that
  change the maths, plugins and ``MISLAB_RENDER_PATH=torch`` get the torch path;
* its own random numbers (the default) are independent of the worker count.
The closed-form tests of tests/test_scenes.py (Lambert's formula, z-scores at every pixel) run through
the compiled path by default and check that it is unbiased with its own random numbers.
"""

from __future__ import annotations

import pytest
import torch

from mislab.scenes import build_scene, make_scene_techniques, sample_direct_illumination
from mislab.scenes import integrand
from mislab.scenes.compiled import RENDER_PATH_VARIABLE, compiled_plan
from mislab.techniques.light_points import UniformAreaSampler
from mislab.techniques.light_selection import LightTechnique, UniformSelection

SPECS = [{"type": "light", "selection": {"type": "trained", "seed": 1, "grid": 4}, "point": "spherical"},
         {"type": "light", "selection": "uniform", "point": "uniform-area"},
         {"type": "light", "selection": "power", "point": "parallel"},
         {"type": "light", "selection": {"type": "nomax", "seed": 1, "grid": 4}, "point": "spherical"},
         {"type": "single-light", "light": 1, "point": "spherical"},
         {"type": "bsdf"}]


@pytest.fixture(scope="module", params=["staircase-2", "veach-mis", "dining-room"])
def scene(request):
    built = build_scene({"type": request.param, "width": 40, "height": 30}, workers=1)
    yield built
    built.close()


def _techniques(scene, dtype):
    specs = [spec for spec in SPECS if spec.get("light", 0) < scene.lights.count]
    return make_scene_techniques(scene, specs, torch.Generator().manual_seed(2), dtype=dtype)


def _tolerances(dtype):
    """(direction atol, pdf / f rtol, fraction of values allowed to differ more).

    float64: rounding only. float32: the torch path computes in float32 (the kernel in float64, then
    rounds the direction), so directions differ by up to ~1e-5 (glossy lobes: pow of float32 values),
    the densities at them accordingly, and a sample within rounding of a light's edge band may flip
    between hit and miss."""
    return (1e-9, 1e-9, 0.0) if dtype == torch.float64 else (1e-4, 1e-3, 2e-3)


def _assert_close_but_flips(actual, expected, rtol, flip_fraction, what):
    scale = expected.abs().clamp(min=1e-30)
    bad = ((actual - expected).abs() > rtol * scale + 1e-300) & ((actual != 0) | (expected != 0))
    assert float(bad.double().mean()) <= flip_fraction, (
        f"{what}: {int(bad.sum())} of {bad.numel()} values differ by more than rtol {rtol}; worst "
        f"{float(((actual - expected).abs() / scale).max()):.3g}")


def _compiled_and_torch_samples(scene, techniques, plan, points, counts, iterations):
    """The compiled plan's (f, pdf, directions) and the torch path's (directions, pdf, f) for the same
    uniforms (``torch_streams=True``, generator seed 5)."""
    f, pdf, directions = plan.sample_block(points, counts, iterations, torch.Generator().manual_seed(5),
                                           keep_directions=True, torch_streams=True)
    reference_directions = integrand._draw(techniques, points, counts, iterations, torch.Generator().manual_seed(5))
    reference_pdf = integrand._all_pdfs(techniques, points, reference_directions)
    flat = reference_directions.reshape(points.count, -1, 3)
    reference_f = integrand._integrand(scene, points, flat, None).reshape(f.shape)
    return f, pdf, directions, reference_directions, reference_pdf, reference_f


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_same_uniforms_same_samples_pdfs_and_f(scene, dtype):
    techniques = _techniques(scene, dtype)
    points = scene.shading_points(dtype).points
    points = points.index(torch.randperm(points.count, generator=torch.Generator().manual_seed(0))[:300])
    counts, iterations = [1] * len(techniques), 3
    plan = compiled_plan(scene, techniques)
    assert plan is not None
    f, pdf, directions, reference_directions, reference_pdf, reference_f = _compiled_and_torch_samples(
        scene, techniques, plan, points, counts, iterations)
    direction_tolerance, rtol, flips = _tolerances(dtype)
    assert f.dtype == pdf.dtype == directions.dtype == dtype
    assert float((directions - reference_directions).abs().max()) < direction_tolerance
    assert float((reference_pdf > 0).double().mean()) > 0.2 and float((reference_f > 0).double().mean()) > 0.05
    _assert_close_but_flips(pdf, reference_pdf, rtol, flips, "pdf")
    _assert_close_but_flips(f, reference_f, rtol, flips, "f")


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_pdfs_and_f_at_any_direction(scene, dtype):
    techniques = _techniques(scene, dtype)
    points = scene.shading_points(dtype).points
    points = points.index(torch.randperm(points.count, generator=torch.Generator().manual_seed(1))[:200])
    generator = torch.Generator().manual_seed(9)
    sphere = torch.nn.functional.normalize(torch.randn(points.count, 64, 3, generator=generator, dtype=dtype), dim=-1)
    # directions at the lights' edges and corners (+- a few rounding steps): the edge band of the ray tests
    lights = scene.lights.to(dtype)
    t = torch.rand(points.count, 64, generator=generator, dtype=dtype)
    light = torch.randint(0, lights.count, (points.count, 64), generator=generator)
    side = torch.randint(0, 4, (points.count, 64), generator=generator)
    u = torch.where(side == 0, t, torch.where(side == 1, torch.ones_like(t), torch.where(side == 2, t, 0 * t)))
    v = torch.where(side == 0, 0 * t, torch.where(side == 1, t, torch.where(side == 2, torch.ones_like(t), t)))
    target = lights.corner[light] + u[..., None] * lights.edge_u[light] + v[..., None] * lights.edge_v[light]
    edges = torch.nn.functional.normalize(target - points.position[:, None], dim=-1)
    directions = torch.cat([sphere, edges], dim=1)
    plan = compiled_plan(scene, techniques)
    _, pdf = plan.evaluate(points, directions)
    reference_pdf = torch.stack([technique.pdf(points, directions) for technique in techniques], dim=-1)
    _, rtol, flips = _tolerances(dtype)
    # directions aimed exactly at an edge sit in the edge band of the ray/light tests, whose boundary is a
    # few rounding steps away: there a hit may flip to a miss between the two implementations
    edge_flips = 5e-3
    _assert_close_but_flips(pdf[:, :64], reference_pdf[:, :64], rtol, flips, "pdf")
    _assert_close_but_flips(pdf[:, 64:], reference_pdf[:, 64:], rtol, edge_flips, "pdf at edges")
    assert float((reference_pdf[:, 64:] > 0).double().mean()) > 0.1  # the edge directions do hit lights
    for restricted in [None] + list(range(scene.lights.count)):
        light_f, _ = plan.evaluate(points, directions, light=restricted)
        reference_f = integrand.evaluate_direct_integrand(scene, points, directions, restricted)
        # uniform directions: the same f
        _assert_close_but_flips(light_f[:, :64], reference_f[:, :64], rtol, flips, f"f (light {restricted})")
        # directions exactly at an edge: the compiled f traces a shadow ray to the light when the ray/light
        # test (with its edge band) says the light is hit, where embree's closest hit may just miss it:
        # the compiled f is then > 0 and the torch f 0 -- never the other way round, never another value
        edge, reference_edge = light_f[:, 64:], reference_f[:, 64:]
        seen = reference_edge.sum(-1) > 0
        _assert_close_but_flips(edge[seen], reference_edge[seen], rtol, edge_flips, f"edge f (light {restricted})")


def test_compiled_path_only_for_declared_forms(monkeypatch):
    scene = build_scene({"type": "quad-over-floor", "width": 8, "height": 6}, workers=1)
    try:
        techniques = make_scene_techniques(scene, [{"type": "light", "selection": "uniform", "point": "spherical"},
                                                   {"type": "bsdf"}])
        assert compiled_plan(scene, techniques) is not None

        class Shifted(UniformAreaSampler):  # changes the maths: must keep its own torch code
            def sample(self, points, light_index, u):
                return super().sample(points, light_index, u.flip(-1))

        class Renamed(LightTechnique):
            pass

        shifted = LightTechnique(UniformSelection(scene.lights.count), Shifted(scene.lights))
        renamed = Renamed(UniformSelection(scene.lights.count), UniformAreaSampler(scene.lights))
        assert shifted.kernel_form() is None and renamed.kernel_form() is None
        assert compiled_plan(scene, [techniques[0], shifted]) is None
        assert compiled_plan(scene, [renamed]) is None
        monkeypatch.setenv(RENDER_PATH_VARIABLE, "torch")
        assert compiled_plan(scene, techniques) is None
        monkeypatch.setenv(RENDER_PATH_VARIABLE, "fast")
        with pytest.raises(ValueError, match=RENDER_PATH_VARIABLE):
            compiled_plan(scene, techniques)
    finally:
        scene.close()


def test_own_random_numbers_do_not_depend_on_workers():
    scene = build_scene({"type": "staircase-2", "width": 32, "height": 24}, workers=2)
    try:
        techniques = make_scene_techniques(scene, SPECS[:2], torch.Generator().manual_seed(1))
        points = scene.shading_points().points
        results = [sample_direct_illumination(scene, points, techniques, [1, 1], 4, torch.Generator().manual_seed(7),
                                              block_samples=800, workers=workers) for workers in (1, 2, 3)]
        for other in results[1:]:  # 2 and 3 threads: the last blocks in parts (map_blocks' split_tail)
            assert torch.equal(results[0][0], other[0]) and torch.equal(results[0][1], other[1])
        f, pdf, _ = results[0]
        assert float((f > 0).double().mean()) > 0.1
        # every sample with f > 0 has pdf > 0 under the technique that drew it
        own_pdf = pdf.gather(-1, torch.tensor([0, 1]).expand(*pdf.shape[:3])[..., None]).squeeze(-1)
        assert not bool(((f.sum(-1) > 0) & (own_pdf == 0)).any())
    finally:
        scene.close()


def test_compiled_estimates_agree_with_torch_path_statistically(monkeypatch):
    """Per pixel, the one-technique estimates of the compiled path (its own random numbers) and of the
    torch path agree within their standard errors (pooled z over all pixels)."""
    scene = build_scene({"type": "staircase-1", "width": 24, "height": 18}, workers=1)
    try:
        techniques = make_scene_techniques(scene, [{"type": "light", "selection": "uniform", "point": "spherical"}])
        points = scene.shading_points().points
        estimates = []
        for path in ("compiled", "torch"):
            monkeypatch.setenv(RENDER_PATH_VARIABLE, path)
            f, pdf, _ = sample_direct_illumination(scene, points, techniques, [1], 64, torch.Generator().manual_seed(3))
            ratio = torch.where(pdf > 0, f[..., 0:1] / pdf.clamp(min=1e-300), torch.zeros(()))[:, :, 0, 0]
            estimates.append((ratio.mean(1), ratio.var(1) / 64))
        (a, va), (b, vb) = estimates
        lit = (va > 0) & (vb > 0)
        assert int(lit.sum()) > 100
        z = (a - b)[lit] / (va + vb)[lit].sqrt()
        assert float(z.abs().max()) < 5.0
        assert abs(float((a - b)[lit].sum() / (va + vb)[lit].sum().sqrt())) < 4.5
    finally:
        scene.close()


def test_kernel_uniforms_are_what_sample_draws():
    scene = build_scene({"type": "staircase-2", "width": 16, "height": 12}, workers=1)
    try:
        techniques = _techniques(scene, torch.float64)
        points = scene.shading_points().points
        for technique in techniques:
            uniforms = technique.kernel_uniforms(points, 5, torch.Generator().manual_seed(4))
            assert uniforms.shape == (points.count, 5, 3)
            assert bool(((uniforms >= 0) & (uniforms < 1)).all())
            # drawing them leaves the generator where sample() leaves it
            g1, g2 = torch.Generator().manual_seed(4), torch.Generator().manual_seed(4)
            technique.kernel_uniforms(points, 5, g1)
            technique.sample(points, 5, g2)
            assert torch.equal(torch.rand(3, generator=g1), torch.rand(3, generator=g2))
    finally:
        scene.close()


def _many_lights_scene(grid: int, stacked: int):
    """See :func:`mislab.testing.scenes.many_emitters_scene` (more stacked lights than the emitter query's
    hit buffer holds)."""
    from mislab.testing.scenes import many_emitters_scene

    return many_emitters_scene(grid, stacked)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_emitter_query_equals_the_walk_over_all_emitters(dtype):
    """Many emitters: the kernel queries embree for the emitters a direction crosses instead of testing
    all of them -- the same numbers (the same candidates in the same order), bit for bit, also where a
    direction crosses more emitters than the query's buffer holds; and the torch path's to rounding."""
    scene = _many_lights_scene(grid=6, stacked=70)  # 106 emitters
    try:
        specs = [{"type": "light", "selection": "power", "point": "spherical"},
                 {"type": "light", "selection": "uniform", "point": "uniform-area"},
                 {"type": "light", "selection": "uniform", "point": "parallel"}, {"type": "bsdf"}]
        techniques = make_scene_techniques(scene, specs, dtype=dtype)
        points = scene.shading_points(dtype).points
        counts = [1, 1, 1, 1]
        walk = compiled_plan(scene, techniques, emitter_query=False)
        query = compiled_plan(scene, techniques)  # >= EMITTER_QUERY_FROM emitters: the query
        assert int(query.emitter_query) != 0 and int(walk.emitter_query) == 0
        f_walk, pdf_walk = walk.sample_block(points, counts, 3, torch.Generator().manual_seed(1))
        f_query, pdf_query = query.sample_block(points, counts, 3, torch.Generator().manual_seed(1))
        assert torch.equal(f_walk, f_query) and torch.equal(pdf_walk, pdf_query)
        # straight up from under the stack: all 70 stacked lights are crossed (pdfs count every one)
        up = torch.zeros(points.count, 1, 3, dtype=dtype)
        up[..., 1] = 1.0
        below = (points.position[:, 0].abs() < 0.4) & (points.position[:, 2].abs() < 0.4)
        assert int(below.sum()) > 0
        _, pdf_up_walk = walk.evaluate(points, up)
        _, pdf_up_query = query.evaluate(points, up)
        assert torch.equal(pdf_up_walk, pdf_up_query) and bool((pdf_up_query[below, 0, 1] > 0).all())
        reference = techniques[1].pdf(points, up)
        _assert_close_but_flips(pdf_up_query[..., 1], reference, _tolerances(dtype)[1], 0.0, "pdf straight up")
        # against the torch path (same uniforms)
        f, pdf, directions = query.sample_block(points, counts, 2, torch.Generator().manual_seed(2),
                                                keep_directions=True, torch_streams=True)
        reference_pdf = integrand._all_pdfs(techniques, points, directions)
        reference_f = integrand._integrand(scene, points, directions.reshape(points.count, -1, 3),
                                           None).reshape(f.shape)
        _, rtol, flips = _tolerances(dtype)
        _assert_close_but_flips(pdf, reference_pdf, rtol, flips, "pdf")
        _assert_close_but_flips(f, reference_f, rtol, flips, "f")
        assert float((f > 0).double().mean()) > 0.05
    finally:
        scene.close()


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_blocks_write_into_the_outputs(dtype):
    """The pipeline's compiled blocks write their rows into the chunk's outputs (no concatenation): the
    same numbers as blocks returned one by one and concatenated; a wrong ``out`` is refused by name."""
    scene = build_scene({"type": "staircase-2", "width": 32, "height": 24}, workers=2)
    try:
        techniques = make_scene_techniques(scene, SPECS[:2], torch.Generator().manual_seed(1), dtype=dtype)
        points = scene.shading_points(dtype).points
        f, pdf, _ = sample_direct_illumination(scene, points, techniques, [1, 1], 3, torch.Generator().manual_seed(5),
                                               block_samples=600, workers=2)
        # the same blocks, each returned and then concatenated (map_blocks' seeds: one draw per block)
        plan = compiled_plan(scene, techniques)
        block_pixels = 600 // 6
        starts = list(range(0, points.count, block_pixels))
        assert len(starts) > 2
        seeds = torch.randint(0, 2**62, (len(starts),), generator=torch.Generator().manual_seed(5)).tolist()
        blocks = [plan.sample_block(points.index(slice(start, start + block_pixels)), [1, 1], 3,
                                    torch.Generator().manual_seed(seed)) for start, seed in zip(starts, seeds)]
        assert torch.equal(f, torch.cat([b[0] for b in blocks])) and torch.equal(pdf, torch.cat([b[1] for b in blocks]))
        assert float((f > 0).double().mean()) > 0.1
        sub = points.index(slice(0, 10))
        out = (torch.empty(10, 3, 2, 3, dtype=dtype), torch.empty(10, 3, 2, 2, dtype=dtype))
        returned = plan.sample_block(sub, [1, 1], 3, torch.Generator().manual_seed(1), out=out)
        assert returned[0] is out[0] and returned[1] is out[1]
        with pytest.raises(ValueError, match="out: pdf must be a torch.float.. tensor of shape"):
            plan.sample_block(sub, [1, 1], 3, torch.Generator().manual_seed(1),
                              out=(out[0], torch.empty(10, 3, 2, 3, dtype=dtype)))
        # one problem of [P, L, K, M, C] outputs (rows strided, each contiguous): the same numbers, in place
        wide = (torch.zeros(10, 2, 3, 2, 3, dtype=dtype), torch.zeros(10, 2, 3, 2, 2, dtype=dtype))
        plan.sample_block(sub, [1, 1], 3, torch.Generator().manual_seed(1), out=(wide[0][:, 1], wide[1][:, 1]))
        assert torch.equal(wide[0][:, 1], out[0]) and torch.equal(wide[1][:, 1], out[1])
        assert not bool(wide[0][:, 0].any()) and not bool(wide[1][:, 0].any())
        with pytest.raises(ValueError, match="whose rows .one per point. are contiguous"):
            plan.sample_block(sub, [1, 1], 3, torch.Generator().manual_seed(1),
                              out=(torch.empty(10, 2, 3, 3, dtype=dtype).transpose(1, 2), out[1]))
    finally:
        scene.close()


def test_branch_free_sincos_is_within_two_ulp_of_libm():
    """kernels.sincos (the vectorizable sincos of the spherical sampler) against numpy over the angles the
    sampler uses (-2 pi, 0) and beyond, quadrant boundaries included."""
    import numpy as np
    from numba import njit

    from mislab.techniques.kernels import sincos

    @njit(cache=True)
    def both(x, sine, cosine):
        for i in range(x.shape[0]):
            sine[i], cosine[i] = sincos(x[i])

    quarter = np.pi / 2 * np.arange(-8, 9)
    x = np.concatenate([np.linspace(-7.0, 7.0, 200_001), quarter, np.nextafter(quarter, 10), np.nextafter(quarter, -10)])
    sine, cosine = np.empty_like(x), np.empty_like(x)
    both(x, sine, cosine)
    assert np.abs(sine - np.sin(x)).max() <= 2.3e-16 and np.abs(cosine - np.cos(x)).max() <= 2.3e-16
    big = np.abs(np.sin(x)) > 1e-3
    assert (np.abs(sine - np.sin(x))[big] <= 2 * np.spacing(np.abs(np.sin(x)))[big]).all()


def test_branch_free_asin_is_within_two_ulp_of_libm():
    """kernels.asin_unit (the inlined arcsine of the spherical set-up) against numpy's on [0, 1]: both of its
    forms, the switch at 0.5 and the ends."""
    import numpy as np
    from numba import njit

    from mislab.techniques.kernels import asin_unit

    @njit(cache=True)
    def all_of(x, out):
        for i in range(x.shape[0]):
            out[i] = asin_unit(x[i])

    x = np.concatenate([np.linspace(0.0, 1.0, 400_001), [0.5, np.nextafter(0.5, 0), np.nextafter(0.5, 1), 1.0,
                                                         np.nextafter(1.0, 0), 1e-300, 5e-324, 0.975]])
    out = np.empty_like(x)
    all_of(x, out)
    reference = np.arcsin(x)
    assert (np.abs(out - reference) <= 2 * np.spacing(reference)).all()
    assert out[x == 1.0][0] == np.pi / 2 and out[x == 0.0][0] == 0.0


def test_kernel_grid_follows_its_table():
    """GridLightSelection.kernel_grid is cached while its table is the same unchanged tensor: an in-place change
    or another table gives the new numbers."""
    from mislab.techniques.light_selection import GridLightSelection

    table = torch.full((8, 3), 1.0 / 3.0, dtype=torch.float64)
    grid = GridLightSelection(torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]), 2, table)
    first = grid.kernel_grid(torch.float64)
    assert grid.kernel_grid(torch.float64)[2] is first[2]
    table[3] = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)  # in place
    changed = grid.kernel_grid(torch.float64)[2]
    assert changed[3].tolist() == [1.0, 0.0, 0.0] and first[2][3].tolist() != [1.0, 0.0, 0.0]
    grid.table = torch.full((8, 3), 0.25, dtype=torch.float64).softmax(-1)
    assert (grid.kernel_grid(torch.float64)[2] == grid.table.numpy()).all()
    assert (grid.kernel_grid(torch.float32)[2] == grid.table.float().double().numpy()).all()


def test_constant_grids_and_emitter_tables_are_shared_until_their_tensors_change():
    """The one-cell grids of Uniform and Power selection and the kernel's emitter table are the same arrays
    render after render (so the stack of a plan's grid tables is reused, not copied), and new numbers after an
    in-place change of what they are made of."""
    import numpy as np

    from mislab.scenes.compiled import _emitter_table_of
    from mislab.techniques.geometry import QuadLights
    from mislab.techniques.kernels import emitter_table
    from mislab.techniques.light_selection import PowerSelection, UniformSelection

    lights = QuadLights(corner=torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]], dtype=torch.float64),
                        edge_u=torch.tensor([[0.5, 0.0, 0.0], [0.5, 0.0, 0.0]], dtype=torch.float64),
                        edge_v=torch.tensor([[0.0, 0.5, 0.0], [0.0, 0.25, 0.0]], dtype=torch.float64),
                        radiance=torch.ones(2, 3, dtype=torch.float64))
    uniform = UniformSelection(2)
    assert uniform.kernel_grid(torch.float32)[2] is uniform.kernel_grid(torch.float32)[2]
    assert uniform.kernel_grid(torch.float64)[2].tolist() == [[0.5, 0.5]]
    power = PowerSelection(lights)
    first = power.kernel_grid(torch.float64)[2]
    assert power.kernel_grid(torch.float64)[2] is first
    assert first.tolist() == [[2.0 / 3.0, 1.0 / 3.0]]
    power.table[0] = 0.25  # in place
    assert power.kernel_grid(torch.float64)[2].tolist() == [[0.25, 1.0 / 3.0]]
    rows = _emitter_table_of(lights)[1]
    assert _emitter_table_of(lights)[1] is rows
    assert np.array_equal(rows, emitter_table(lights)[1])
    lights.corner[1, 2] = 2.0  # in place
    moved = _emitter_table_of(lights)[1]
    assert moved is not rows and np.array_equal(moved, emitter_table(lights)[1]) and moved[1, 2] == 2.0


def test_point_arrays_and_the_scene_lights_match_are_kept_until_their_tensors_change():
    """The float64 arrays of float32 shading points are converted once while the tensors (or views of the same
    rows) are unchanged, and again after an in-place change; float64 contiguous points are not copied at all.
    The check that a technique's emitters are the scene's is answered again after an in-place change."""
    import numpy as np

    from mislab.scenes.compiled import _are_scene_lights, point_arrays
    from mislab.techniques.geometry import QuadLights, ShadingPoints

    generator = torch.Generator().manual_seed(3)
    position, normal, wo, albedo = (torch.rand(6, 3, generator=generator) for _ in range(4))
    points = ShadingPoints(position, normal, wo, albedo, torch.zeros(6))
    first = point_arrays(points)
    again = point_arrays(ShadingPoints(position[:], normal[:], wo[:], albedo[:], points.exponent[:]))  # views
    assert all(a is b for a, b in zip(first, again))
    assert np.array_equal(first[0], position.double().numpy()) and first[0].dtype == np.float64
    position[2, 1] = 5.0  # in place
    moved = point_arrays(points)
    assert moved[0] is not first[0] and moved[0][2, 1] == 5.0 and moved[1] is not first[1]
    as_float64 = ShadingPoints(*(t.double() for t in (position, normal, wo, albedo)), torch.zeros(6, dtype=torch.float64))
    assert np.shares_memory(point_arrays(as_float64)[0], as_float64.position.numpy())

    scene_lights = QuadLights(corner=torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64),
                              edge_u=torch.tensor([[0.5, 0.0, 0.0]], dtype=torch.float64),
                              edge_v=torch.tensor([[0.0, 0.1, 0.0]], dtype=torch.float64),
                              radiance=torch.ones(1, 3, dtype=torch.float64))
    lights = scene_lights.to(torch.float32)
    assert _are_scene_lights(lights, scene_lights) and _are_scene_lights(lights, scene_lights)
    lights.corner[0, 0] = 0.25  # in place
    assert not _are_scene_lights(lights, scene_lights)
    scene_lights.corner[0, 0] = 0.25
    assert _are_scene_lights(lights, scene_lights)


def test_point_arrays_from_many_threads_at_once_are_each_their_points():
    """Conversions of many different float32 point sets from 4 threads at once (more sets than the cache keeps:
    it evicts while others read and fill it) each return their own points' numbers, and the cache stays bounded."""
    from concurrent.futures import ThreadPoolExecutor

    import numpy as np

    from mislab.scenes import compiled

    generator = torch.Generator().manual_seed(5)
    sets = [compiled.ShadingPoints(*(torch.rand(40, 3, generator=generator) for _ in range(4)), torch.rand(40))
            for _ in range(48)]

    def convert(index: int) -> bool:
        points = sets[index % len(sets)]
        arrays = compiled.point_arrays(points)
        return all(np.array_equal(array, tensor.double().numpy()) for array, tensor in
                   zip(arrays, (points.position, points.normal, points.wo, points.albedo, points.exponent)))

    with ThreadPoolExecutor(4) as pool:
        assert all(pool.map(convert, range(600)))
    assert len(compiled._POINT_ARRAYS) <= 16


def test_no_false_shadows_at_grazing_angles_on_a_light():
    """A shadow ray towards a light seen at a grazing angle (veach-mis: the (point, light) pairs with the
    smallest |cos| at the light, directions to uniform points on it) is never blocked where the torch
    path's closest hit sees the light: the ray must end far enough before the emitter that embree's float32
    intersection (whose error in t grows as 1 / |cos|) does not report the emitter itself. Ending at
    (1 - 1e-4) of the distance, it did (robust or not)."""
    scene = build_scene({"type": "veach-mis", "width": 128, "height": 96}, workers=1)
    try:
        dtype = torch.float32
        points = scene.shading_points(dtype).points
        lights = scene.lights.to(dtype)
        centre = lights.corner + 0.5 * (lights.edge_u + lights.edge_v)  # [L, 3]
        towards = torch.nn.functional.normalize(centre[None] - points.position[:, None], dim=-1)  # [P, L, 3]
        cos_light = (towards * lights.normal[None]).sum(-1)  # < 0: x in front
        cos_surface = (towards * points.normal[:, None]).sum(-1)
        usable = (cos_light < 0) & (cos_surface > 0.05)
        grazing = torch.where(usable, -cos_light, torch.full_like(cos_light, 2.0)).reshape(-1).argsort()[:256]
        point, light = grazing // lights.count, grazing % lights.count
        near = points.index(point)
        uv = torch.rand(near.count, 32, 2, generator=torch.Generator().manual_seed(4), dtype=dtype)
        light = light[:, None].expand(-1, 32)
        target = lights.corner[light] + uv[..., :1] * lights.edge_u[light] + uv[..., 1:] * lights.edge_v[light]
        directions = torch.nn.functional.normalize(target - near.position[:, None], dim=-1)
        techniques = make_scene_techniques(scene, [{"type": "light", "selection": "uniform", "point": "uniform-area"}],
                                           torch.Generator().manual_seed(2), dtype=dtype)
        f, _ = compiled_plan(scene, techniques).evaluate(near, directions)
        reference_f = integrand.evaluate_direct_integrand(scene, near, directions, None)
        lit = reference_f.sum(-1) > 0
        assert int(lit.sum()) > 1000
        false_shadows = lit & (f.sum(-1) == 0)
        assert int(false_shadows.sum()) == 0, f"{int(false_shadows.sum())} false shadows of {int(lit.sum())} lit samples"
    finally:
        scene.close()


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_kernel_grid_cell_is_the_selection_cell(dtype):
    """The compiled path's own cell look-up (kernel._grid_row) gives GridLightSelection.cell_index's cell at
    random points, at every cell boundary (where the rounding of (x - low) / extent * resolution decides),
    outside the box and on an axis of zero extent."""
    import numpy as np
    from numba import njit

    from mislab.scenes.kernel import _grid_row
    from mislab.techniques.light_selection import GridLightSelection

    @njit(cache=True)
    def rows(cells, bounds, position, round32, out):
        for p in range(position.shape[0]):
            out[p] = _grid_row(cells, bounds, 0, position[p, 0], position[p, 1], position[p, 2], round32)

    for box, resolution in (([[-1.3, 0.1, 2.0], [4.7, 3.1, 9.0]], (7, 5, 3)), ([[0.0, 1.0, 2.0], [1.0, 1.0, 3.0]], (4, 3, 2))):
        bounds = torch.tensor(box, dtype=torch.float64)
        grid = GridLightSelection(bounds, resolution, torch.ones(int(np.prod(resolution)), 2))
        generator = torch.Generator().manual_seed(3)
        low, high = bounds.to(dtype)
        random = low + (high - low) * (1.4 * torch.rand(4000, 3, generator=generator, dtype=dtype) - 0.2)
        edges = [low[a] + (high[a] - low[a]) * torch.arange(resolution[a] + 1, dtype=dtype) / resolution[a]
                 for a in range(3)]
        boundary = torch.stack(torch.meshgrid(*edges, indexing="ij"), dim=-1).reshape(-1, 3)
        near = torch.cat([boundary, torch.nextafter(boundary, boundary + 1), torch.nextafter(boundary, boundary - 1)])
        positions = torch.cat([random, near])
        bounds_out, resolution_out, _ = grid.kernel_grid(dtype)
        cells = np.zeros((1, 4), dtype=np.int64)
        cells[0, :3] = resolution_out
        out = np.zeros(positions.shape[0], dtype=np.int64)
        rows(cells, bounds_out[None], positions.double().numpy(), dtype == torch.float32, out)
        assert np.array_equal(out, grid.cell_index(positions).numpy())


MESH_EXAMPLE = __import__("pathlib").Path(__file__).resolve().parents[1] / "configs" / "scenes" / "mesh-example.yaml"
TRIANGLE_SPECS = [{"type": "light", "selection": "uniform", "point": "uniform-area"},
                  {"type": "light", "selection": "power", "point": "uniform-area"},
                  {"type": "bsdf"}]


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_triangle_emitters_same_uniforms_same_samples_pdfs_and_f(dtype):
    """Triangle emitters (configs/scenes/mesh-example.yaml: 22 triangle emitters) take the compiled path for
    uniform-area light sampling and the BSDF, and give the torch path's directions, pdfs and f for the
    same uniforms (and its pdfs and f at directions uniform on the sphere); spherical sampling of triangle
    emitters keeps the torch path."""
    import yaml

    spec = yaml.safe_load(MESH_EXAMPLE.read_text())
    for key in ("meshes",):
        for mesh in spec[key]:
            mesh["file"] = str((MESH_EXAMPLE.parent / mesh["file"]).resolve())
    spec.update(width=32, height=24)
    scene = build_scene(spec, workers=1)
    try:
        assert type(scene.lights).__name__ == "TriangleLights"
        techniques = make_scene_techniques(scene, TRIANGLE_SPECS, torch.Generator().manual_seed(2), dtype=dtype)
        points = scene.shading_points(dtype).points
        counts, iterations = [1] * len(techniques), 4
        plan = compiled_plan(scene, techniques)
        assert plan is not None
        f, pdf, directions, reference_directions, reference_pdf, reference_f = _compiled_and_torch_samples(
            scene, techniques, plan, points, counts, iterations)
        direction_tolerance, rtol, flips = _tolerances(dtype)
        assert float((directions - reference_directions).abs().max()) < direction_tolerance
        assert float((reference_pdf[..., 0] > 0).double().mean()) > 0.2 and float((reference_f > 0).double().mean()) > 0.05
        _assert_close_but_flips(pdf, reference_pdf, rtol, flips, "pdf")
        _assert_close_but_flips(f, reference_f, rtol, flips, "f")
        sphere = torch.nn.functional.normalize(torch.randn(points.count, 32, 3, generator=torch.Generator().manual_seed(7),
                                                           dtype=dtype), dim=-1)
        f_any, pdf_any = plan.evaluate(points, sphere)
        reference_any = torch.stack([technique.pdf(points, sphere) for technique in techniques], dim=-1)
        _assert_close_but_flips(pdf_any, reference_any, rtol, flips, "pdf at any direction")
        _assert_close_but_flips(f_any, integrand.evaluate_direct_integrand(scene, points, sphere, None), rtol, flips,
                                "f at any direction")
        # the emitter query (many emitters; forced here) tests the same candidates: the same numbers
        query = compiled_plan(scene, techniques, emitter_query=True)
        f_query, pdf_query = query.sample_block(points, counts, iterations, torch.Generator().manual_seed(5),
                                                torch_streams=True)
        assert torch.equal(f_query, f) and torch.equal(pdf_query, pdf)
        spherical = make_scene_techniques(scene, [{"type": "light", "selection": "uniform", "point": "spherical"}],
                                          torch.Generator().manual_seed(2), dtype=dtype)
        assert compiled_plan(scene, spherical) is None
    finally:
        scene.close()


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_per_light_problems_in_one_call_equal_one_call_per_light(dtype):
    """CompiledProblems (every light's problem of a block in one kernel call, the per-light pipeline's
    path) gives exactly the numbers of each light's plan called one after the other on the same generator:
    with the kernel's own streams (the same seeds, drawn in light order) and with the torch path's uniforms
    (``torch_streams``), for Veach's techniques and for ones with per-point set-ups (Spherical, Parallel);
    and the pipeline writes those numbers."""
    from mislab.scenes import make_per_light_techniques, sample_per_light_problems
    from mislab.scenes.compiled import compiled_problems

    scene = build_scene({"type": "veach-mis", "width": 24, "height": 18}, workers=1)
    try:
        points = scene.shading_points(dtype).points
        for specs in ([{"type": "bsdf"}, {"type": "light", "selection": "uniform", "point": "uniform-area"}],
                      [{"type": "light", "point": "spherical"}, {"type": "bsdf"}, {"type": "light", "point": "parallel"}]):
            groups = make_per_light_techniques(scene, specs, torch.Generator().manual_seed(0), dtype=dtype)
            plans = [compiled_plan(scene, group) for group in groups]
            problems = compiled_problems(plans, range(scene.lights.count))
            assert problems is not None
            counts = [1] * len(specs)
            for torch_streams in (False, True):
                f, pdf = problems.sample_block(points, counts, 3, torch.Generator().manual_seed(7),
                                               torch_streams=torch_streams)
                generator = torch.Generator().manual_seed(7)
                each = [plan.sample_block(points, counts, 3, generator, light=light, torch_streams=torch_streams)
                        for light, plan in enumerate(plans)]
                assert f.shape == (points.count, scene.lights.count, 3, len(specs), 3)
                assert torch.equal(f, torch.stack([e[0] for e in each], dim=1))
                assert torch.equal(pdf, torch.stack([e[1] for e in each], dim=1))
                assert float((f > 0).double().mean()) > 0.05
            # the pipeline (blocks of 100 points, written in place) against its blocks rendered light by light
            f, pdf, _ = sample_per_light_problems(scene, points, groups, counts, 3, torch.Generator().manual_seed(5),
                                                  block_samples=100 * 3 * len(specs) * scene.lights.count)
            starts = list(range(0, points.count, 100))
            seeds = torch.randint(0, 2**62, (len(starts),), generator=torch.Generator().manual_seed(5)).tolist()
            for start, seed in zip(starts, seeds):
                generator = torch.Generator().manual_seed(seed)
                sub = points.index(slice(start, start + 100))
                each = [plan.sample_block(sub, counts, 3, generator, light=light) for light, plan in enumerate(plans)]
                assert torch.equal(f[start:start + 100], torch.stack([e[0] for e in each], dim=1))
                assert torch.equal(pdf[start:start + 100], torch.stack([e[1] for e in each], dim=1))
        with pytest.raises(ValueError, match="out: f must be a torch.float.. tensor of shape"):
            problems.sample_block(points.index(slice(0, 4)), counts, 3, torch.Generator(),
                                  out=(torch.empty(4, 3, 3, 3, 3, dtype=dtype), torch.empty(4, 4, 3, 3, 3, dtype=dtype)))
    finally:
        scene.close()


@pytest.mark.parametrize("path", ["compiled", "torch"])
def test_pipeline_writes_into_given_outputs(monkeypatch, path):
    """``out=`` (a caller's reused buffers): both pipelines write the numbers they return without it into
    the given tensors and return them; a wrong buffer is refused by name before any work."""
    from mislab.scenes import make_per_light_techniques, sample_per_light_problems

    monkeypatch.setenv(RENDER_PATH_VARIABLE, path)
    scene = build_scene({"type": "veach-mis", "width": 12, "height": 9}, workers=2)
    try:
        points = scene.shading_points(torch.float64).points
        specs = [{"type": "bsdf"}, {"type": "light", "selection": "uniform", "point": "uniform-area"}]
        single = make_scene_techniques(scene, specs, torch.Generator().manual_seed(0))
        groups = make_per_light_techniques(scene, specs, torch.Generator().manual_seed(0))
        lights = scene.lights.count
        for sample, techniques, problems in ((sample_direct_illumination, single, ()),
                                             (sample_per_light_problems, groups, (lights,))):
            expected_f, expected_pdf, _ = sample(scene, points, techniques, [1, 1], 2, torch.Generator().manual_seed(3),
                                                 block_samples=200, workers=2)
            out = (torch.full((points.count, *problems, 2, 2, 3), float("nan"), dtype=torch.float64),
                   torch.full((points.count, *problems, 2, 2, 2), float("nan"), dtype=torch.float64))
            f, pdf, _ = sample(scene, points, techniques, [1, 1], 2, torch.Generator().manual_seed(3),
                               block_samples=200, workers=2, out=out)
            assert f is out[0] and pdf is out[1]
            assert torch.equal(f, expected_f) and torch.equal(pdf, expected_pdf)
            assert float((f > 0).double().mean()) > 0.02
            with pytest.raises(ValueError, match=r"out: pdf must be a contiguous torch.float64 tensor of shape"):
                sample(scene, points, techniques, [1, 1], 2, torch.Generator(), out=(out[0], out[1].float()))
            with pytest.raises(ValueError, match=r"out: f must be a contiguous"):
                sample(scene, points, techniques, [1, 1], 2, torch.Generator(), out=(out[0][:-1], out[1]))
    finally:
        scene.close()
