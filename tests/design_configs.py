"""Tiny scene-design configs for the tests (the shipped configs' form at test sizes)."""

from __future__ import annotations

import copy

SPHERICAL = {"type": "light", "selection": "uniform", "point": "spherical"}
UNIFORM_AREA = {"type": "light", "selection": "uniform", "point": "uniform-area"}
PARALLEL = {"type": "light", "selection": "uniform", "point": "parallel"}
LEARNED_PLANE = {"type": "learned-plane", "selection": "uniform", "initial_fraction": 0.5}

TRAINED = {"type": "light", "selection": {"type": "trained", "grid": 4, "training_samples": 4, "seed": 2},
           "point": "spherical"}
NOMAX = {"type": "light", "selection": {"type": "nomax", "grid": 4, "training_samples": 4, "seed": 2},
         "point": "spherical"}
UNIFORM = {"type": "light", "selection": "uniform", "point": "spherical"}
LEARNED_SELECTION = {"type": "light", "selection": {"type": "learned", "grid": 4}, "point": "spherical"}

TINY_REFERENCE = {"light_samples": 4, "batches": 2}


def _without_weight_maps(methods: list[dict]) -> list[dict]:
    """Methods without weight maps (their replay pass and PNGs: the rendering tests cover them)."""
    return [dict(method, weight_map=False) for method in methods]


def plane_design(scene: dict, **changes) -> dict:
    """A plane_orientation design: Spherical fixed, the paper's three comparisons, K = 2."""
    raw = {
        "design": "plane_orientation", "seed": 3, "show_progress": False, "threads": 1,
        "scene": dict(scene), "reference": dict(TINY_REFERENCE),
        "learned": {"technique": copy.deepcopy(LEARNED_PLANE)},
        "training": {"proposal": [SPHERICAL, UNIFORM_AREA, PARALLEL], "fixed": [SPHERICAL], "max_pixels": 64,
                     "held_out_pixels": 64, "samples_per_pixel": 9, "steps": 2},
        "budget": {"samples_per_technique": 2, "equal_time": False},
        "methods": _without_weight_maps([
            {"label": "Spherical alone", "techniques": [SPHERICAL], "counts": [2], "weighting": {"method": "balance"}},
            {"label": "Direct Sp+UniArea", "techniques": [SPHERICAL, UNIFORM_AREA], "weighting": {"method": "direct"}},
            {"label": "Direct Sp+Par", "techniques": [SPHERICAL, PARALLEL], "weighting": {"method": "direct"}},
            {"label": "Direct Sp+Learned", "techniques": [SPHERICAL, LEARNED_PLANE], "weighting": {"method": "direct"}},
        ]),
        "comparisons": [
            {"name": "learned-vs-parallel", "method": "Direct Sp+Learned", "baseline": "Direct Sp+Par"},
            {"name": "learned-vs-spherical", "method": "Direct Sp+Learned", "baseline": "Spherical alone"},
            {"name": "parallel-vs-spherical", "method": "Direct Sp+Par", "baseline": "Spherical alone", "paper": 2.12},
        ],
    }
    return copy.deepcopy(dict(raw, **changes))


def selection_design(scene: dict, trained_seed: int = 2, **changes) -> dict:
    """A light_selection design: Trained fixed (its table trained with ``trained_seed``), a learned
    table on its grid, K = 2."""
    trained = copy.deepcopy(TRAINED)
    trained["selection"]["seed"] = trained_seed
    nomax = copy.deepcopy(NOMAX)
    nomax["selection"]["seed"] = trained_seed
    raw = {
        "design": "light_selection", "seed": 3, "show_progress": False, "threads": 1,
        "scene": dict(scene), "reference": dict(TINY_REFERENCE),
        "learned": {"technique": copy.deepcopy(LEARNED_SELECTION)},
        "training": {"proposal": [trained, UNIFORM], "fixed": [trained], "max_pixels": 64, "held_out_pixels": 64,
                     "samples_per_pixel": 8, "steps": 2},
        "budget": {"samples_per_technique": 2, "equal_time": False},
        "methods": _without_weight_maps([
            {"label": "Direct Train+Uni", "techniques": [trained, UNIFORM], "weighting": {"method": "direct"}},
            {"label": "Direct Train+NoMax", "techniques": [trained, nomax], "weighting": {"method": "direct"}},
            {"label": "Direct Train+Learned", "techniques": [trained, LEARNED_SELECTION],
             "weighting": {"method": "direct"}},
        ]),
        "comparisons": [
            {"name": "learned-vs-nomax", "method": "Direct Train+Learned", "baseline": "Direct Train+NoMax"},
            {"name": "nomax-vs-uniform", "method": "Direct Train+NoMax", "baseline": "Direct Train+Uni", "paper": 3.7},
        ],
    }
    return copy.deepcopy(dict(raw, **changes))
