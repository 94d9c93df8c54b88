"""Contract tests GENERATED from the weighting-method registry (mislab.testing.weighting).

Every example of every registered weighting method is checked on the contract problem (N = 3 1-D
techniques against exact theory): option errors name the option; unbiased methods pass a z-test at
two K and consistent-but-biased ones lose their bias like 1/K; the exact variance of mislab.theory
matches the replicates where it claims 'exact'; weights sum to 1 (and give the estimate by Eq. 1);
float32 and float64 agree; the streaming combiner equals the one-shot estimate for every block split.
A method added to the registry (in mislab or by a plugin imported before collection) is tested here
without editing this file. The last tests check that the checks can fail: broken methods must be
rejected with a message naming the check.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest
from pydantic import Field

from mislab.estimators.heuristics import balance_estimate, balance_weights, power_estimate
from mislab.estimators.registry import WEIGHTINGS, NoOptions, Samples, WeightingMethod
from mislab.registry import Options, Spec
from mislab.testing import check_weighting, weighting_examples

pytestmark = pytest.mark.usefixtures("single_torch_thread")  # tests/conftest.py

EXAMPLES = weighting_examples()


@pytest.mark.parametrize("spec", [spec for _, spec in EXAMPLES], ids=[label for label, _ in EXAMPLES])
def test_weighting_contract(spec):
    check_weighting(spec)


def test_every_registered_method_has_an_example_and_the_examples_cover_every_option():
    for entry in WEIGHTINGS:
        assert entry.examples, entry.name
        given = {option for example in entry.examples for option in example}
        required = {name for name, field in entry.options.model_fields.items() if field.is_required()}
        assert required <= given, (entry.name, required - given)


def test_every_example_spec_pickles_to_itself():
    import pickle

    for _, raw in EXAMPLES:
        spec = WEIGHTINGS.parse(raw)
        assert pickle.loads(pickle.dumps(spec)) == spec


def test_the_package_method_table_lists_every_built_in_method_and_option():
    """mislab.estimators' docstring table (the reference the README follows) matches the registry."""
    import mislab.estimators

    table = mislab.estimators.__doc__
    for entry in WEIGHTINGS:
        if not entry.origin.startswith("mislab.estimators"):
            continue
        assert f"``{entry.name}``" in table, entry.name
        for option in entry.options.model_fields:
            assert option in table, (entry.name, option)


# ------------------------------------------------------------------------------ the checks can fail
def _spec(entry: WeightingMethod, **options: Any) -> Spec[WeightingMethod]:
    return Spec(entry, entry.options.model_validate(options), "method")


BALANCE = WEIGHTINGS.entry("balance")


def _failures(spec: Spec[WeightingMethod]) -> str:
    with pytest.raises(AssertionError) as error:
        check_weighting(spec, replicas=2000)
    return str(error.value)


def test_weights_that_do_not_sum_to_one_are_biased_and_rejected():
    def shrunk_weights(options, pdf, counts):
        return 0.9 * balance_weights(pdf, counts)

    def shrunk(options, samples: Samples):
        return 0.9 * balance_estimate(samples.f, samples.pdf, samples.counts)

    broken = dataclasses.replace(BALANCE, name="broken-shrunk", estimate=shrunk, weights=shrunk_weights,
                                 exact_weights=None)
    text = _failures(_spec(broken))
    assert "weights: do not sum to 1" in text and "float64: biased at K = 4" in text


def test_a_streaming_combiner_that_drops_blocks_is_rejected():
    class FirstBlockOnly:
        def __init__(self, spec, context):
            self.value = None
            self.spec = spec

        def update(self, f, pdf):
            if self.value is None:
                self.value = balance_estimate(f, pdf, (1, 2, 1))

        def result(self):
            return self.value

        def alpha(self):
            return None

    broken = dataclasses.replace(BALANCE, name="broken-stream", combiner=FirstBlockOnly)
    assert "streaming: blocks [1, 1, 1, 1" in _failures(_spec(broken))


def test_options_without_constraints_and_a_wrong_exact_variance_are_rejected():
    class Loose(Options):
        beta: Any = Field(2.0, description="unchecked")

    def power_any(options, samples: Samples):
        return power_estimate(samples.f, samples.pdf, samples.counts, float(options.beta))

    # claims the balance heuristic's exact weights but estimates with the power heuristic
    broken = dataclasses.replace(BALANCE, name="broken-options", options=Loose, estimate=power_any, weights=None)
    text = _failures(_spec(broken))
    assert "options: a value of the wrong type (beta=<object" in text and "raised TypeError, not ValueError" in text
    assert "exact variance" in text and "but the replicates give" in text


def test_an_unknown_option_must_be_an_error_naming_it():
    class Forgiving(NoOptions):
        model_config = dict(NoOptions.model_config, extra="ignore")

    broken = dataclasses.replace(BALANCE, name="broken-extra", options=Forgiving)
    assert "options: an option the method does not have (no_such_option=1) was accepted" in _failures(_spec(broken))


def test_a_consistent_method_whose_bias_does_not_shrink_is_rejected():
    def offset(options, samples: Samples):   # "consistent", but biased by a constant
        return balance_estimate(samples.f, samples.pdf, samples.counts) + 0.05

    broken = dataclasses.replace(BALANCE, name="broken-bias", estimate=offset, weights=None, exact_weights=None,
                                 unbiased=False)
    assert "the bias does not shrink like 1/K" in _failures(_spec(broken))



# ------------------------------------------------------------------------------ every method in every YAML
def test_every_registered_method_runs_in_a_rendering_and_a_1d_config(tmp_path):
    """The first example of every registered method in a tiny rendering config (3 techniques, counts
    (1, 2, 1) as on the contract problem) and in a 1-D config: each runs, is finite, has weight maps
    exactly when it has per-sample weights, and a ladder K it cannot take is skipped with the reason."""
    import json

    import yaml

    from mislab.cli import main
    from mislab.estimators.registry import has_weights, iteration_multiple

    techniques = [{"type": "light", "selection": "uniform", "point": "spherical"},
                  {"type": "light", "selection": "uniform", "point": "uniform-area"}, {"type": "bsdf"}]
    entries = list(WEIGHTINGS)
    labels = [f"m{index} {entry.name}" for index, entry in enumerate(entries)]
    render = {"scene": {"type": "quad-over-floor", "width": 10, "height": 8}, "seed": 3,
              "reference": {"light_samples": 4, "batches": 2, "root": str(tmp_path / "references")},
              "budget": {"samples_per_technique": 4, "ladder": [1, 4], "equal_time": False},
              "methods": [{"label": label, "techniques": techniques, "counts": [1, 2, 1],
                           "weighting": {"method": entry.name, **dict(entry.examples[0])}}
                          for label, entry in zip(labels, entries)]}
    (tmp_path / "render.yaml").write_text(yaml.safe_dump(render))
    assert main(["run", str(tmp_path / "render.yaml"), "--out", str(tmp_path / "render")]) == 0
    metrics = json.loads((tmp_path / "render" / "metrics.json").read_text())
    for label, entry in zip(labels, entries):
        result = metrics["methods"][label]
        assert result["weighting"]["method"] == entry.name and result["nonfinite_pixels"] == 0, label
        assert ("weights_npz" in result["files"]) == has_weights(entry), label
        first = metrics["ladder"][label][0]            # K = 1
        multiple = iteration_multiple(WEIGHTINGS.parse(result["weighting"]), [1, 2, 1], 1)
        if entry.min_iterations > 1 or multiple > 1:
            assert "skipped" in first and "K" in first["skipped"], (label, first)
        else:
            assert first["mse"] is not None, label
    lab = {"problem": {"domain": [0.0, 1.0], "integrand": {"terms": [{"type": "gaussian", "loc": 0.55, "scale": 0.1}]},
                       "techniques": [{"type": "truncated_normal", "loc": 0.3, "scale": 0.15, "low": 0.0, "high": 1.0},
                                      {"type": "truncated_normal", "loc": 0.65, "scale": 0.2, "low": 0.0, "high": 1.0},
                                      {"type": "uniform", "low": 0.0, "high": 1.0}],
                       "counts": [1, 2, 1]},
           "methods": [{"method": entry.name, **dict(entry.examples[0]), "label": label}
                       for label, entry in zip(labels, entries)],
           "iterations": [4], "replicas": 50, "charts": False}
    (tmp_path / "lab.yaml").write_text(yaml.safe_dump(lab))
    assert main(["run", str(tmp_path / "lab.yaml"), "--out", str(tmp_path / "lab")]) == 0
    results = json.loads((tmp_path / "lab" / "metrics.json").read_text())["methods"]
    assert [results[label]["method"] for label in labels] == [entry.name for entry in entries]
    assert all(results[label]["by_iterations"][0]["all_finite"] for label in labels)

