"""Light-sampling techniques: normalization, sampler/pdf agreement, Jacobians, selection tables.

Fixed shading points and lights (mislab.testing.techniques): a ceiling light, a tilted light,
a tiny light (spherical falls back to uniform area), a point whose tangent plane cuts the ceiling light
(Parallel clips it), a point with every light behind its tangent plane (Parallel cannot sample).
Tolerances: quadrature checks use 10 x the difference between the order-n and order-n/2 Gauss rules;
Monte Carlo checks use 5 standard errors; chi-square tests reject at p < 1e-4.

The contract of every registered technique (normalization, chi-square, own-sample pdf, float32 and
float64) is tests/test_technique_contracts.py (generated from the registries); this module checks
what the contract's fixture leaves out -- the point whose tangent plane cuts a light, rules split at
Parallel's clip line, other lights -- and the pieces (Jacobians, tables, cell lookup, errors).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mislab.config import ConfigError
from mislab.techniques import (
    DirectionTechnique,
    GridLightSelection,
    LightTechnique,
    ParallelSampler,
    PowerSelection,
    QuadLights,
    ShadingPoints,
    SingleLightTechnique,
    SphericalSampler,
    UniformAreaSampler,
    UniformSelection,
    intersect_lights,
    make_technique,
    nomax_table,
    plane_projection_pdf,
    projected_light_polygon,
    sample_plane_projection,
    train_light_table,
)
from mislab.techniques.geometry import intersect_parallelogram
from mislab.techniques.light_points import spherical_rectangle_solid_angle
from mislab.testing.techniques import (
    clip_square,
    integrate_over_light,
    light_arrays,
    light_chi_square_pvalue,
    point_pdf_fn,
    quadrature_tolerance,
)
from mislab.testing.techniques import contract_lights as make_lights
from mislab.testing.techniques import fixture_points as make_points

CLIP = 0.05  # Parallel clip distance in these tests: keeps 1/cos^3 bounded (<= (d/0.05)^3) for quadrature
BOUNDS = torch.tensor([[-1.0, -1.0, -0.5], [2.0, 1.5, 2.6]], dtype=torch.float64)


pytestmark = pytest.mark.usefixtures("single_torch_thread")  # tests/conftest.py


def samplers(lights):
    return {
        "uniform-area": UniformAreaSampler(lights),
        "spherical": SphericalSampler(lights),
        "parallel": ParallelSampler(lights, clip_epsilon=CLIP),
    }


def clip_for(name, points, index):
    if name != "parallel":
        return None
    return points.normal[index].numpy(), CLIP


# ---------------------------------------------------------------------------------- normalization


@pytest.mark.parametrize("name", ["uniform-area", "spherical", "parallel"])
def test_single_light_pdf_integrates_to_one(name):
    """Integral of each light's solid-angle pdf over the directions towards the light = 1 where it can
    sample (independent (u, v)-Gauss quadrature with the A cos_l / d^2 Jacobian), 0 elsewhere."""
    lights, points = make_lights(), make_points()
    sampler = samplers(lights)[name]
    able = sampler.can_sample(points)
    checked = 0
    for light in range(lights.count):
        technique = SingleLightTechnique(sampler, light)
        for index in range(points.count):
            high, low = integrate_over_light(point_pdf_fn(technique, points, index), points.position[index].numpy(),
                                             light_arrays(lights, light), clip=clip_for(name, points, index))
            expected = 1.0 if bool(able[index, light]) else 0.0
            assert abs(high - expected) <= quadrature_tolerance(high, low), (name, light, index, high, low)
            checked += int(expected == 1.0)
    assert checked >= 6  # the configuration really exercises sampling


def test_cases_are_as_designed():
    """The fixture has the geometric situations the tests claim to cover."""
    lights, points = make_lights(), make_points()
    omega = spherical_rectangle_solid_angle(points.position[:, None], lights.corner[None], lights.edge_u[None],
                                            lights.edge_v[None])
    assert bool((omega[:, 2] < 1e-5).all()) and bool((omega[:, 2] > 0).all())  # tiny light: fallback
    parallel = ParallelSampler(lights, clip_epsilon=CLIP)
    area = parallel.projected_area(points)
    _, count, _ = projected_light_polygon(points.position[2], points.normal[2], lights.corner[0], lights.edge_u[0],
                                          lights.edge_v[0], CLIP)
    assert int(count) >= 3 and float(area[2, 0]) > 0  # point 2 sees a clipped part of light 0
    below = ((lights.corner[0] - points.position[2]) @ points.normal[2]) < 0
    assert bool(below)
    assert not bool(parallel.can_sample(points)[3].any())  # point 3: every light behind its tangent plane
    assert bool(UniformAreaSampler(lights).can_sample(points)[3].all())


def light_spec(selection, point, **point_options):
    """A nested ``light`` spec; trained / nomax selections with a small fixed training."""
    if selection in ("trained", "nomax"):
        selection = {"type": selection, "grid": 2, "training_samples": 32, "seed": 7}
    if point == "parallel":
        point_options.setdefault("clip_epsilon", CLIP)
    return {"type": "light", "selection": selection, "point": {"type": point, **point_options}}


@pytest.mark.parametrize("selection", ["uniform", "power", "trained", "nomax"])
@pytest.mark.parametrize("point", ["uniform-area", "spherical", "parallel"])
def test_light_technique_pdf_integrates_to_one(selection, point):
    """sum_l P_eff(l|x) p_l integrates to 1 where some light can be sampled, else the pdf is 0, at the
    point whose tangent plane cuts light 0 (Parallel's rules split at its clip line; the other points
    are the contract's, tests/test_technique_contracts.py). The fixture's lights do not overlap in
    direction, so the sphere integral is the sum of the per-light integrals."""
    lights, points = make_lights(), make_points()
    technique = make_technique(light_spec(selection, point), lights, BOUNDS)
    assert isinstance(technique, DirectionTechnique)
    able = technique.effective_probabilities(points).sum(-1) > 0
    for index in (2,):
        total_high = total_low = 0.0
        for light in range(lights.count):
            high, low = integrate_over_light(point_pdf_fn(technique, points, index), points.position[index].numpy(),
                                             light_arrays(lights, light), clip=clip_for(point, points, index))
            total_high, total_low = total_high + high, total_low + low
        expected = 1.0 if bool(able[index]) else 0.0
        assert abs(total_high - expected) <= quadrature_tolerance(total_high, total_low), (index, total_high)


# ---------------------------------------------------------------------------------- samples follow the pdf


def chi_square_pvalue(technique, points, index, lights, clip, count=30000, seed=0):
    """Binned test of samples against the pdf (mislab.testing.techniques.light_chi_square_pvalue):
    bins = (light, u-bin, v-bin) of the hit point, plus 'no light hit'; expected probabilities by
    Gauss quadrature of the pdf over each bin (split at ``clip``); pooled below 5 expected samples."""
    return light_chi_square_pvalue(technique, points, index, lights, count=count, seed=seed, clip=clip)


@pytest.mark.parametrize("point", ["uniform-area", "spherical", "parallel"])
@pytest.mark.parametrize("index", [1, 2])
def test_single_light_samples_follow_pdf(point, index):
    """The tilted light 1 (point 1) and the light cut by the tangent plane (point 2); light 0 at the
    contract's points is tests/test_technique_contracts.py."""
    lights, points = make_lights(), make_points()
    light = 0 if index != 1 else 1
    technique = SingleLightTechnique(samplers(lights)[point], light)
    pvalue = chi_square_pvalue(technique, points, index, lights, clip_for(point, points, index))
    assert pvalue > 1e-4, pvalue


@pytest.mark.parametrize("point", ["uniform-area", "spherical", "parallel"])
def test_pdf_positive_at_own_samples(point):
    """Where a technique can sample, its pdf is > 0 (and finite) at every sample it draws;
    where it cannot, the samples are unit vectors and the pdf is 0."""
    lights, points = make_lights(), make_points()
    for clip in (CLIP, 1e-3):
        sampler = samplers(lights)[point] if point != "parallel" else ParallelSampler(lights, clip)
        technique = LightTechnique(UniformSelection(lights.count), sampler)
        directions = technique.sample(points, 4000, torch.Generator().manual_seed(5))
        assert torch.allclose(directions.norm(dim=-1), torch.ones(()).double())
        pdf = technique.pdf(points, directions)
        able = technique.effective_probabilities(points).sum(-1) > 0
        assert bool(torch.isfinite(pdf).all())
        assert bool((pdf[able] > 0).all()), (point, clip, (pdf[able] <= 0).sum())
        assert bool((pdf[~able] == 0).all())


def test_parallel_cannot_sample_below_horizon():
    lights, points = make_lights(), make_points()
    technique = LightTechnique(UniformSelection(lights.count), ParallelSampler(lights))
    directions = technique.sample(points, 100, torch.Generator().manual_seed(0))
    assert torch.allclose(directions[3], points.normal[3].expand(100, 3))
    random_dirs = torch.nn.functional.normalize(torch.randn(points.count, 5000, 3, dtype=torch.float64,
                                                            generator=torch.Generator().manual_seed(1)), dim=-1)
    assert bool((technique.pdf(points, random_dirs)[3] == 0).all())


def test_zero_power_lights_give_zero_pdf():
    lights = make_lights()
    dark = QuadLights(lights.corner, lights.edge_u, lights.edge_v, torch.zeros_like(lights.radiance))
    points = make_points()
    technique = LightTechnique(PowerSelection(dark), SphericalSampler(dark))
    directions = technique.sample(points, 50, torch.Generator().manual_seed(0))
    assert bool(torch.isfinite(directions).all())
    assert bool((technique.pdf(points, directions) == 0).all())


def test_overlapping_lights_pdf_is_sum():
    """Two lights seen in the same direction: the mixture pdf is sum_l P(l) p_l(w)."""
    lights = make_lights()
    big = QuadLights(torch.tensor([[-1.0, -1.0, 3.0]]), torch.tensor([[0.0, 2.0, 0.0]]),
                     torch.tensor([[2.0, 0.0, 0.0]]), torch.ones(1, 3)).to(torch.float64)
    both = QuadLights(*(torch.cat([a[:1], b]) for a, b in zip(
        (lights.corner, lights.edge_u, lights.edge_v, lights.radiance),
        (big.corner, big.edge_u, big.edge_v, big.radiance))))
    points = make_points().index(slice(0, 1))
    direction = torch.nn.functional.normalize(torch.tensor([[[0.0, 0.1, 2.0]]], dtype=torch.float64)
                                              - points.position[:, None], dim=-1)
    sampler = SphericalSampler(both)
    mixture = LightTechnique(UniformSelection(2), sampler).pdf(points, direction)
    singles = [SingleLightTechnique(sampler, light).pdf(points, direction) for light in range(2)]
    assert bool((singles[0] > 0).all()) and bool((singles[1] > 0).all())
    assert torch.allclose(mixture, 0.5 * (singles[0] + singles[1]), rtol=1e-12)


# ---------------------------------------------------------------------------------- Jacobians


def finite_difference_solid_angle(map_fn, coords, step=1e-5):
    """|dw/da x dw/db| for the map (a, b) -> unit direction, by central differences."""
    a, b = coords
    da = (map_fn(a + step, b) - map_fn(a - step, b)) / (2 * step)
    db = (map_fn(a, b + step) - map_fn(a, b - step)) / (2 * step)
    return torch.linalg.cross(da, db).norm()


def test_uniform_area_conversion_matches_finite_jacobian():
    lights, points = make_lights(), make_points()
    sampler = UniformAreaSampler(lights)
    for index, light, uv in [(0, 0, (0.3, 0.6)), (1, 1, (0.8, 0.2)), (2, 0, (0.1, 0.9))]:
        x = points.position[index]
        def direction(u, v, light=light, x=x):
            y = lights.corner[light] + u * lights.edge_u[light] + v * lights.edge_v[light]
            return torch.nn.functional.normalize(y - x, dim=-1)
        jacobian = finite_difference_solid_angle(direction, uv)  # d omega / (du dv); p_uv = 1
        w = direction(*uv)[None, None]
        pdf = sampler.pdf(points.index(slice(index, index + 1)), w)[0, 0, light]
        assert abs(float(pdf) * float(jacobian) - 1) < 1e-7, float(pdf) * float(jacobian)


def test_plane_projection_pdf_matches_finite_jacobian():
    """p(w) = 1 / (A_proj (m.w)^3) is the uniform plane density 1/A_proj over d omega / dA_plane."""
    lights, points = make_lights(), make_points()
    x, m = points.position[1], torch.nn.functional.normalize(torch.tensor([0.3, -0.2, 1.0], dtype=torch.float64), dim=0)
    _, _, areas = projected_light_polygon(x, m, lights.corner[0], lights.edge_u[0], lights.edge_v[0])
    area = areas.sum()
    helper = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    e1 = torch.nn.functional.normalize(torch.linalg.cross(m, helper), dim=0)
    e2 = torch.linalg.cross(m, e1)
    y = lights.corner[0] + 0.4 * lights.edge_u[0] + 0.7 * lights.edge_v[0]
    z = (y - x) / ((y - x) @ m)
    coords = (float(z @ e1), float(z @ e2))
    def direction(a, b):
        return torch.nn.functional.normalize(m + a * e1 + b * e2, dim=-1)
    jacobian = finite_difference_solid_angle(direction, coords)  # d omega / dA_plane
    w = direction(*coords)
    pdf = plane_projection_pdf(x, m, lights.corner[0], lights.edge_u[0], lights.edge_v[0], w[None])
    assert abs(float(pdf[0]) * float(jacobian) * float(area) - 1) < 1e-7


def test_projected_area_matches_independent_quadrature():
    """A_proj = integral over the clipped light of dA_plane/dA_light = cos_l/d^2 / (m.w)^3 (Gauss rule)."""
    lights, points = make_lights(), make_points()
    for index in (0, 1, 2):
        x, m = points.position[index].numpy(), points.normal[index].numpy()
        def plane_jacobian(direction):  # dA_plane / d omega = 1 / (m . w)^3
            return 1.0 / (direction @ m) ** 3
        high, low = integrate_over_light(plane_jacobian, x, light_arrays(lights, 0), clip=(m, CLIP))
        _, _, areas = projected_light_polygon(points.position[index], points.normal[index], lights.corner[0],
                                              lights.edge_u[0], lights.edge_v[0], CLIP)
        assert abs(float(areas.sum()) - high) <= quadrature_tolerance(high, low), (index, float(areas.sum()), high)


# ---------------------------------------------------------------------------------- differentiability


def test_plane_projection_gradients_match_finite_differences():
    lights, points = make_lights(), make_points()
    corner, edge_u, edge_v = lights.corner[0], lights.edge_u[0], lights.edge_v[0]
    x = points.position[2]  # clipped case: the clip vertices move with the plane normal
    targets = torch.stack([corner + a * edge_u + b * edge_v for a, b in [(0.3, 0.8), (0.6, 0.9), (0.5, 0.7)]])
    directions = torch.nn.functional.normalize(targets - x, dim=-1)
    normal = torch.tensor([1.0, 0.05, 0.1], dtype=torch.float64, requires_grad=True)
    def pdf(m):
        return plane_projection_pdf(x, m, corner, edge_u, edge_v, directions, clip_epsilon=CLIP)
    assert bool((pdf(normal) > 0).all())
    assert torch.autograd.gradcheck(pdf, (normal,), eps=1e-6, atol=1e-8, rtol=1e-5)
    u = torch.tensor([[0.2, 0.3], [0.7, 0.9], [0.45, 0.1]], dtype=torch.float64)
    def sample(m):
        return sample_plane_projection(x, m, corner, edge_u, edge_v, u, clip_epsilon=CLIP)[0]
    assert torch.autograd.gradcheck(sample, (normal,), eps=1e-6, atol=1e-8, rtol=1e-5)
    gradient, = torch.autograd.grad(pdf(normal).sum(), normal)
    assert bool(torch.isfinite(gradient).all()) and float(gradient.abs().sum()) > 0


def test_plane_projection_gradient_finite_where_empty():
    """No NaN gradients where the projection is empty (light entirely below the plane)."""
    lights, points = make_lights(), make_points()
    normal = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64, requires_grad=True)
    directions = torch.nn.functional.normalize(torch.randn(10, 3, dtype=torch.float64,
                                                           generator=torch.Generator().manual_seed(0)), dim=-1)
    pdf = plane_projection_pdf(points.position[3], normal, lights.corner[0], lights.edge_u[0], lights.edge_v[0],
                               directions)
    assert bool((pdf == 0).all())
    pdf.sum().backward()
    assert bool(torch.isfinite(normal.grad).all())


# ---------------------------------------------------------------------------------- selection


def test_trained_table_estimates_unoccluded_contribution():
    """A one-cell grid of zero extent puts every training point at x; then the estimated contribution
    of light l is mean(Le_l) * Omega_l(x) (integral of cos_l / d^2 over the light). Replicas with
    different seeds give the Monte Carlo error of the normalized probabilities (5-sigma bound)."""
    lights = make_lights()
    x = torch.tensor([0.2, 0.1, 0.3], dtype=torch.float64)
    bounds = torch.stack([x, x])
    omega = spherical_rectangle_solid_angle(x, lights.corner, lights.edge_u, lights.edge_v)
    contribution = lights.radiance.mean(-1) * omega
    exact = contribution / contribution.sum()
    replicas = torch.stack([train_light_table(lights, bounds, 1, 4000, torch.Generator().manual_seed(s), floor=0.0)[0]
                            for s in range(12)])
    mean, error = replicas.mean(0), replicas.std(0) / math.sqrt(12)
    assert bool(((mean - exact).abs() <= 5 * error + 1e-12).all()), (mean, exact, error)


def test_trained_and_nomax_tables():
    lights = make_lights()
    generator = torch.Generator().manual_seed(0)
    table = train_light_table(lights, BOUNDS, (3, 2, 4), 16, generator)
    assert table.shape == (24, lights.count)
    assert torch.allclose(table.sum(-1), torch.ones(24, dtype=torch.float64))
    assert bool((table > 0).all())  # pbrt-style floor keeps every light selectable
    again = train_light_table(lights, BOUNDS, (3, 2, 4), 16, torch.Generator().manual_seed(0))
    assert torch.equal(table, again)  # deterministic given the generator
    nomax = nomax_table(table)
    strongest = table.argmax(-1)
    assert bool((nomax.gather(-1, strongest[:, None]) == 0).all())
    assert torch.allclose(nomax.sum(-1), torch.ones(24, dtype=torch.float64))
    others = table.scatter(-1, strongest[:, None], 0.0)
    assert torch.allclose(nomax, others / others.sum(-1, keepdim=True))
    single = nomax_table(torch.ones(3, 1, dtype=torch.float64))
    assert bool((single == 0).all())  # L = 1: NoMax cannot sample


def test_grid_cell_lookup():
    table = torch.eye(8, dtype=torch.float64)[:, :8]
    grid = GridLightSelection(torch.tensor([[0.0, 0, 0], [2.0, 2, 2]]), 2, table)
    positions = torch.tensor([[0.5, 0.5, 0.5], [1.5, 0.5, 1.5], [-3.0, 9.0, 1.0], [2.0, 2.0, 2.0]])
    assert grid.cell_index(positions).tolist() == [0, 5, 3, 7]
    centers = grid.cell_centers()
    assert grid.cell_index(centers).tolist() == list(range(8))
    flat = GridLightSelection(torch.tensor([[0.0, 0, 1], [2.0, 2, 1]]), 2, table)
    assert flat.cell_index(torch.tensor([[0.5, 1.5, 1.0]])).tolist() == [2]
    with pytest.raises(ValueError, match="bounds"):
        GridLightSelection(torch.tensor([[1.0, 0, 0], [0.0, 1, 1]]), 2, table)
    with pytest.raises(ValueError, match="table"):
        GridLightSelection(torch.tensor([[0.0, 0, 0], [1.0, 1, 1]]), 3, table)


def test_selection_probabilities_sum_to_one():
    lights, points = make_lights(), make_points()
    for selection in ("uniform", "power", "trained", "nomax"):
        options = {"grid": 4, "seed": 1} if selection in ("trained", "nomax") else {}
        technique = make_technique({"type": "light", "selection": {"type": selection, **options}}, lights, BOUNDS)
        probabilities = technique.selection.probabilities(points)
        assert torch.allclose(probabilities.sum(-1), torch.ones(points.count, dtype=torch.float64))
    power = PowerSelection(lights).probabilities(points)[0]
    assert torch.allclose(power, lights.power / lights.power.sum())


# ---------------------------------------------------------------------------------- API, dtypes, errors


def test_float32_matches_float64():
    lights64, points64 = make_lights(), make_points()
    lights32, points32 = make_lights(torch.float32), make_points(torch.float32)
    for point in ("uniform-area", "spherical", "parallel"):
        spec = {"type": "light", "selection": {"type": "trained", "grid": 2, "seed": 2}, "point": point}
        t64 = make_technique(spec, lights64, BOUNDS)
        t32 = make_technique(spec, lights32, BOUNDS.float())
        directions = t64.sample(points64, 2000, torch.Generator().manual_seed(0))
        p64 = t64.pdf(points64, directions)
        p32 = t32.pdf(points32, directions.float())
        assert p32.dtype == torch.float32
        samples32 = t32.sample(points32, 500, torch.Generator().manual_seed(0))
        assert samples32.dtype == torch.float32 and bool(torch.isfinite(samples32).all())
        close = torch.isclose(p32.double(), p64, rtol=2e-3, atol=0)
        assert float(close.double().mean()) > 0.995, point  # hit-status flips only at light edges


def test_registry_errors_name_the_key():
    lights = make_lights()
    with pytest.raises(ConfigError, match=r"key 'point.type'.*'uniform-area', 'spherical', 'parallel'"):
        make_technique({"type": "light", "point": "cosine"}, lights, BOUNDS)
    with pytest.raises(ConfigError, match=r"key 'selection.type'.*'uniform', 'power', 'trained', 'nomax'"):
        make_technique({"type": "light", "selection": "best"}, lights, BOUNDS)
    with pytest.raises(ConfigError, match="key 'light'"):
        make_technique({"type": "single-light", "light": 7}, lights, BOUNDS)
    with pytest.raises(ConfigError, match="key 'selection.grid'"):
        make_technique({"type": "light", "selection": {"type": "trained", "grid": 0, "seed": 1}}, lights, BOUNDS)
    with pytest.raises(ConfigError, match="key 'selection.seed'"):
        make_technique({"type": "light", "selection": "trained"}, lights, BOUNDS)
    with pytest.raises(ConfigError, match=r"key 'colour': unknown option of technique 'bsdf'; choose one of \['name'\]"):
        make_technique({"type": "bsdf", "colour": 1}, lights, BOUNDS)
    with pytest.raises(ConfigError, match=r"key 'type': unknown technique 'magic'; choose one of \['bsdf', 'light', "
                                          r"'single-light', 'learned-plane'\]"):
        make_technique({"type": "magic"}, lights, BOUNDS)
    single = make_technique({"type": "single-light", "light": 1, "point": "uniform-area"}, lights)
    assert single.name == "light1+uniform-area"


def test_options_of_a_part_are_errors_at_the_wrong_level():
    """The pre-nesting flat form is an error naming the key and saying where the option belongs;
    trained-only options are not options of other selections."""
    lights = make_lights()
    with pytest.raises(ConfigError, match=r"key 'methods\[0\].techniques\[1\].grid': not an option here \(choose one of "
                                          r"\['selection', 'point', 'name'\]\).*selection: "
                                          r"\{type: trained, grid: ...\}"):
        make_technique({"type": "light", "selection": "trained", "grid": 32}, lights, BOUNDS,
                       path="methods.0.techniques.1")
    with pytest.raises(ConfigError, match=r"key 'clip_epsilon': .*point: \{type: parallel, clip_epsilon"):
        make_technique({"type": "light", "point": "parallel", "clip_epsilon": 0.1}, lights, BOUNDS)
    with pytest.raises(ConfigError, match=r"key 'selection.grid': unknown option of light selection 'uniform'; choose one of \[\]"):
        make_technique({"type": "light", "selection": {"type": "uniform", "grid": 8}}, lights, BOUNDS)
    with pytest.raises(ConfigError, match=r"key 'point.min_solid_angle'"):
        make_technique({"type": "light", "point": {"type": "parallel", "min_solid_angle": 1e-4}}, lights, BOUNDS)


def test_string_shorthand_equals_the_mapping_with_defaults():
    from mislab.techniques.registry import parse_technique_spec, seed_form

    short = parse_technique_spec({"type": "light", "selection": "power", "point": "parallel"})
    long = parse_technique_spec({"type": "light", "selection": {"type": "power"},
                                 "point": {"type": "parallel", "clip_epsilon": 1e-3}})
    assert short.dump() == long.dump()
    assert seed_form(short) == seed_form(long) == {"type": "light", "selection": "power", "point": "parallel"}


def test_spherical_rejects_non_rectangles():
    lights = make_lights()
    skewed = QuadLights(lights.corner, lights.edge_u, lights.edge_u + lights.edge_v, lights.radiance)
    with pytest.raises(ValueError, match="rectangular"):
        SphericalSampler(skewed)
    UniformAreaSampler(skewed)  # parallelograms are fine for the other samplers
    ParallelSampler(skewed)


def test_shape_errors():
    lights, points = make_lights(), make_points()
    technique = LightTechnique(UniformSelection(lights.count), SphericalSampler(lights))
    with pytest.raises(ValueError, match="directions"):
        technique.pdf(points, torch.zeros(2, 3, 3, dtype=torch.float64))
    with pytest.raises(ValueError, match="count"):
        technique.sample(points, 0, torch.Generator())
    with pytest.raises(ValueError, match="lights"):
        LightTechnique(UniformSelection(2), SphericalSampler(lights))


def test_plane_parallel_to_light_is_uniform_area():
    """Projecting onto a plane parallel to the light (m = -n_light) rescales the light uniformly, so the
    plane-projection pdf equals the uniform-area pdf (two independent formulas for the same density)."""
    lights, points = make_lights(), make_points()
    uniform_area = UniformAreaSampler(lights)
    for light in (0, 1):
        m = -lights.normal[light]
        one = points.index(slice(0, 2))
        targets = torch.stack([lights.corner[light] + a * lights.edge_u[light] + b * lights.edge_v[light]
                               for a, b in [(0.1, 0.2), (0.5, 0.5), (0.9, 0.7)]])
        directions = torch.nn.functional.normalize(targets[None] - one.position[:, None], dim=-1)
        plane = plane_projection_pdf(one.position, m.expand(2, 3), lights.corner[light], lights.edge_u[light],
                                     lights.edge_v[light], directions)
        area = uniform_area.pdf(one, directions)[..., light]
        assert torch.allclose(plane, area, rtol=1e-10), (plane, area)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_random_configurations_stress(dtype):
    """300 random rectangles (sizes 0.01..10, distances 0.03..30, random orientations and shading
    normals), each sampled 64 times by every point sampler: samples are finite unit vectors and hit
    their own light with pdf > 0 wherever the sampler can sample. In float32 a sample within rounding
    distance of a light edge can miss in the pdf's ray test: allowed for < 1e-3 of the samples."""
    generator = torch.Generator().manual_seed(11)
    count = 300  # one light per point: the samplers' [P, L] set-up is count^2
    def rand(*shape):
        return torch.rand(*shape, generator=generator, dtype=torch.float64)
    normal = torch.nn.functional.normalize(torch.randn(count, 3, generator=generator, dtype=torch.float64), dim=-1)
    helper = torch.where(normal[:, 2:].abs() < 0.9, torch.tensor([0.0, 0, 1]).double(), torch.tensor([1.0, 0, 0]).double())
    axis_u = torch.nn.functional.normalize(torch.linalg.cross(helper, normal), dim=-1)
    axis_v = torch.linalg.cross(normal, axis_u)
    edge_u, edge_v = axis_u * 10 ** (rand(count, 1) * 3 - 2), axis_v * 10 ** (rand(count, 1) * 3 - 2)
    center = torch.nn.functional.normalize(torch.randn(count, 3, generator=generator, dtype=torch.float64), dim=-1) \
        * 10 ** (rand(count, 1) * 3 - 1.5)
    lights = QuadLights(center - 0.5 * edge_u - 0.5 * edge_v, edge_u, edge_v, torch.ones(count, 3)).to(dtype)
    shading = torch.nn.functional.normalize(torch.randn(count, 3, generator=generator, dtype=torch.float64), dim=-1)
    points = ShadingPoints(torch.zeros(count, 3, dtype=dtype), shading.to(dtype), shading.to(dtype),
                           torch.ones(count, 3, dtype=dtype), torch.zeros(count, dtype=dtype))
    own = torch.arange(count)
    for sampler in (UniformAreaSampler(lights), SphericalSampler(lights), ParallelSampler(lights)):
        directions = sampler.sample(points, own[:, None].expand(count, 64), rand(count, 64, 2).to(dtype))
        assert bool(torch.isfinite(directions).all())
        assert torch.allclose(directions.norm(dim=-1), torch.ones((), dtype=dtype), atol=1e-5)
        able = sampler.can_sample(points)[own, own]
        if isinstance(sampler, ParallelSampler):
            pdf = plane_projection_pdf(points.position, points.normal, lights.corner, lights.edge_u, lights.edge_v,
                                       directions, sampler.clip_epsilon)
        else:  # front-side hit of the own light (the uniform-area and spherical pdfs are > 0 exactly there)
            hits = intersect_parallelogram(points.position[:, None], directions, lights.corner[:, None],
                                           lights.edge_u[:, None], lights.edge_v[:, None])[0]
            pdf = hits.to(dtype)
        assert int(able.sum()) > 90
        misses = int((pdf[able] <= 0).sum())
        allowed = 0 if dtype == torch.float64 else 1e-3 * pdf[able].numel()
        assert misses <= allowed, (sampler.name, misses)


def lambert_polygon_integral(position, normal, vertices):
    """Closed form of the integral of max(0, n . w) over the solid angle of a polygon lying on the positive
    side of the tangent plane (Lambert 1760): (1/2) |sum_i angle(v_i, v_i+1) n . unit(v_i x v_i+1)|."""
    relative = [np.asarray(v) - position for v in vertices]
    total = 0.0
    for i in range(len(relative)):
        a, b = relative[i], relative[(i + 1) % len(relative)]
        cross = np.cross(a, b)
        angle = math.atan2(np.linalg.norm(cross), a @ b)
        total += angle * (normal @ cross) / np.linalg.norm(cross)
    return 0.5 * abs(total)


def clipped_light_vertices(position, normal, light, eps):
    """3-D vertices of the part of the light with (y - x) . n >= eps (clipped in (u, v), independent code)."""
    corner, edge_u, edge_v = light
    polygon = clip_square(float((corner - position) @ normal - eps), float(edge_u @ normal), float(edge_v @ normal))
    return [corner + u * edge_u + v * edge_v for u, v in polygon]


@pytest.mark.parametrize("spec", [
    {"type": "light", "selection": "uniform", "point": "uniform-area"},
    {"type": "light", "selection": "power", "point": "spherical"},
    {"type": "light", "selection": {"type": "trained", "grid": 2, "seed": 4},
     "point": {"type": "parallel", "clip_epsilon": CLIP}},
    {"type": "single-light", "light": 0, "point": {"type": "parallel", "clip_epsilon": CLIP}},
    {"type": "bsdf"},
])
def test_unbiased_irradiance_against_lambert_formula(spec):
    """E[f / p] with f = mean(Le) max(0, n.w) (no occlusion) equals Lambert's closed form over the
    technique's support (lights clipped at the horizon; at clip_epsilon for Parallel); 5 standard errors."""
    lights, points = make_lights(), make_points()
    points = points.index(slice(0, 3))
    points = ShadingPoints(points.position, points.normal, points.wo, points.albedo, torch.zeros(3, dtype=torch.float64))
    technique = make_technique(spec, lights, BOUNDS)
    count = 40000
    directions = technique.sample(points, count, torch.Generator().manual_seed(2))
    pdf = technique.pdf(points, directions)
    hits = intersect_lights(points.position, directions, lights)
    emitted = lights.radiance.mean(-1)
    lit = hits.hit.double()
    if spec["type"] == "single-light":
        lit = lit * (torch.arange(lights.count) == spec["light"]).double()
    radiance = (lit * emitted).sum(-1)  # (the fixture's lights do not overlap in direction)
    f = radiance * (directions * points.normal[:, None]).sum(-1).clamp(min=0)
    ratio = torch.where(pdf > 0, f / pdf.clamp(min=1e-300), torch.zeros_like(f))
    estimate, error = ratio.mean(-1), ratio.std(-1) / math.sqrt(count)
    for index in range(points.count):
        x, n = points.position[index].numpy(), points.normal[index].numpy()
        point = spec.get("point")
        eps = CLIP if isinstance(point, dict) and point["type"] == "parallel" else 0.0
        used = [spec["light"]] if spec["type"] == "single-light" else range(lights.count)
        exact = 0.0
        for light in used:
            vertices = clipped_light_vertices(x, n, light_arrays(lights, light), eps)
            if len(vertices) >= 3:
                exact += float(emitted[light]) * lambert_polygon_integral(x, n, vertices)
        assert exact > 0
        assert abs(float(estimate[index]) - exact) <= 5 * float(error[index]) + 1e-12, \
            (spec, index, float(estimate[index]), exact, float(error[index]))


def test_tiny_light_fallback_samples_follow_pdf():
    """Solid angle < min_solid_angle: spherical samples uniformly on the area and reports that pdf."""
    lights, points = make_lights(), make_points()
    sampler = SphericalSampler(lights)
    assert bool((sampler.solid_angle(points)[:2, 2] < sampler.min_solid_angle).all())
    technique = SingleLightTechnique(sampler, 2)
    for index in (0, 1):
        pvalue = chi_square_pvalue(technique, points, index, lights, None, count=20000)
        assert pvalue > 1e-4, (index, pvalue)
    # just above the threshold the Urena sampler is used: with min_solid_angle = 0 the same test passes
    exact = SingleLightTechnique(SphericalSampler(lights, min_solid_angle=0.0), 2)
    assert chi_square_pvalue(exact, points, 0, lights, None, count=20000) > 1e-4
