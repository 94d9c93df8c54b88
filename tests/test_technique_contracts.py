"""Contract tests GENERATED from the technique registries (mislab.testing.techniques).

Every example of every registered direction technique -- a ``light`` technique for every light
selection example x point sampler example -- and of every 1-D technique is checked in float32 and
float64: the pdf integrates to 1 (0 where the technique cannot sample), the samples follow the pdf
(chi-square), the pdf is > 0 at own samples. An entry added to a registry (in mislab or by a
plugin imported before collection) is tested here without editing this file. The last tests check
that the checks can fail: broken techniques must be rejected with a message naming the check.
"""

from __future__ import annotations

import dataclasses
import pickle

import pytest
import torch
from pydantic import Field

from mislab.registry import Registry
from mislab.techniques import TECHNIQUES, LightTechnique, SphericalSampler, UniformAreaSampler, UniformSelection
from mislab.techniques.oned import Uniform
from mislab.techniques.registry import DirectionTechniqueEntry, TechniqueOptions
from mislab.testing import (
    CONTRACT_EMITTERS,
    check_direction_technique,
    check_technique_1d,
    contract_lights,
    direction_technique_examples,
    technique_1d_examples,
)

pytestmark = pytest.mark.usefixtures("single_torch_thread")  # tests/conftest.py

DTYPES = pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
DIRECTION = direction_technique_examples()
ONE_D = technique_1d_examples()


@DTYPES
@pytest.mark.parametrize("emitters", sorted(CONTRACT_EMITTERS))
@pytest.mark.parametrize("spec", [spec for _, spec in DIRECTION], ids=[label for label, _ in DIRECTION])
def test_direction_technique_contract(spec, emitters, dtype):
    """Every technique on quad lights and on triangle emitters (two of them sharing an edge, as in a
    mesh): the same samplers take both kinds (the triangle pdfs go through the embree emitter query)."""
    check_direction_technique(spec, dtype=dtype, lights=CONTRACT_EMITTERS[emitters]())


@DTYPES
@pytest.mark.parametrize("spec", [spec for _, spec in ONE_D], ids=[label for label, _ in ONE_D])
def test_technique_1d_contract(spec, dtype):
    check_technique_1d(spec, dtype=dtype)


def test_every_example_spec_pickles_to_itself():
    """Specs cross process boundaries by name; ``uniform`` is a light selection AND a 1-D technique
    (before the fix a pickled 1-D ``uniform`` came back as a light selection and failed)."""
    from mislab.techniques.registry import TECHNIQUES_1D

    for registry, examples in ((TECHNIQUES, DIRECTION), (TECHNIQUES_1D, ONE_D)):
        for _, raw in examples:
            spec = registry.parse(raw)
            assert pickle.loads(pickle.dumps(spec)) == spec


def test_every_entry_and_combination_is_generated():
    names = {spec["type"] for _, spec in DIRECTION}
    assert names == set(TECHNIQUES.names())
    combinations = {(spec["selection"]["type"], spec["point"]["type"]) for _, spec in DIRECTION if spec["type"] == "light"}
    selections, points = {s for s, _ in combinations}, {p for _, p in combinations}
    assert combinations == {(s, p) for s in selections for p in points}   # every light selection x every point sampler
    assert {"uniform", "power", "trained", "nomax", "learned"} <= selections   # (registered at collection time;
    assert {"uniform-area", "spherical", "parallel"} <= points                 # plugin tests add entries later)
    assert {spec["type"] for _, spec in ONE_D} == {"uniform", "truncated_normal", "piecewise_constant", "linear_ramp",
                                                  "mixture"}


def test_a_new_entry_is_expanded_over_its_parts():
    """A registry's entry with a point-sampler part and two examples: one spec per example x sampler."""
    from mislab.techniques.registry import POINT_SAMPLERS

    class Options(TechniqueOptions):
        parts = {"point": POINT_SAMPLERS}
        light: int = Field(0, ge=0, description="the light")
        point: POINT_SAMPLERS.field() = Field("spherical", description="the sampler")

    registry = Registry("contract-test technique", entry_type=DirectionTechniqueEntry)
    entry = TECHNIQUES.entry("single-light")
    registry.register(dataclasses.replace(entry, name="one-light", options=Options, origin="",
                                          examples=({"light": 0}, {"light": 1, "point": "parallel"})))
    specs = [spec for _, spec in direction_technique_examples(registry)]
    assert len(specs) == len(POINT_SAMPLERS) + 1
    assert {"type": "one-light", "light": 1, "point": "parallel"} in specs


# ------------------------------------------------------------------------------------------ the checks fail


class _ScaledPdf(LightTechnique):
    """pdf() reports twice the density the sampler draws from."""

    def pdf(self, points, directions, hits=None):
        return 2 * super().pdf(points, directions, hits)


class _SampleOtherPdf(LightTechnique):
    """Samples by uniform-area sampling but reports the (normalized) Spherical pdf."""

    def __init__(self, lights):
        super().__init__(UniformSelection(lights.count), SphericalSampler(lights), name="mismatched")
        self.area = LightTechnique(UniformSelection(lights.count), UniformAreaSampler(lights))

    def sample(self, points, count, generator):
        return self.area.sample(points, count, generator)


def test_direction_checks_reject_broken_techniques():
    lights = contract_lights()
    scaled = _ScaledPdf(UniformSelection(lights.count), SphericalSampler(lights), name="scaled")
    with pytest.raises(AssertionError, match=r"point 0: the pdf integrates to 2\.0000"):
        check_direction_technique(scaled)
    with pytest.raises(AssertionError, match="samples do not follow the pdf"):
        check_direction_technique(_SampleOtherPdf(lights))


class _ScaledUniform(Uniform):
    def _pdf(self, x):
        return 2 * super()._pdf(x)


class _ShiftedSampler(Uniform):
    def _icdf(self, u):
        return super()._icdf(u * u)


def test_1d_checks_reject_broken_techniques():
    with pytest.raises(AssertionError, match="integrates to 2"):
        check_technique_1d(_ScaledUniform(0.0, 1.0, dtype=torch.float64))
    with pytest.raises(AssertionError, match="samples do not follow the cdf"):
        check_technique_1d(_ShiftedSampler(0.0, 1.0, dtype=torch.float64))


# ------------------------------------------------------------------------------------------ one file


def test_a_point_sampler_in_one_file_is_configurable_generated_and_checked_in_one_call(monkeypatch):
    """The test plugin's point sampler (tests/plugins/mislab_test_plugin/technique.py: class, options,
    registration in one file): configs accept it in the nested form with errors naming the key, the
    contract generator combines it with every light selection and single-light, and its author checks
    it in one call (float32 here)."""
    from pathlib import Path

    from mislab.experiments.runner import parse_config

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parent / "plugins"))
    import mislab_test_plugin  # noqa: F401  (registers plugin-swapped-area)

    specs = [spec for _, spec in direction_technique_examples() if spec.get("point", {}).get("type")
             == "plugin-swapped-area"]
    from mislab.techniques.registry import LIGHT_SELECTIONS

    assert len(specs) == len(LIGHT_SELECTIONS) + 1, specs  # one per light selection, and single-light
    report = check_direction_technique({"type": "light", "selection": "power", "point": "plugin-swapped-area"},
                                       dtype=torch.float32)
    assert report.name == "power+plugin-swapped-area" and len(report.pvalues) == 3

    def config(point):
        return {"scene": {"type": "quad-over-floor"}, "budget": {"samples_per_technique": 1},
                "methods": [{"label": "a", "techniques": [{"type": "light", "point": point},
                                                          {"type": "single-light", "light": 0, "point": point}],
                             "weighting": {"method": "balance"}}]}

    parsed = parse_config(config({"type": "plugin-swapped-area", "swap": False}))
    assert parsed.methods[0].techniques[1].options.point.options.swap is False
    with pytest.raises(ValueError, match=r"key 'methods\[0\].techniques\[0\].point.swop': unknown option of point sampler "
                                         r"'plugin-swapped-area'; choose one of \['swap'\]"):
        parse_config(config({"type": "plugin-swapped-area", "swop": True}))
