"""What a scene design learned, in numbers: the ``learned`` block of its metrics.json and learned.json.

* :func:`selection_statistics` -- a learned light-selection table against the Trained table it was
  trained next to: per cell the probability of the cell's strongest (Trained) light, how often
  that light was occluded in training, and total-variation distances to NoMax, Trained and Uniform;
* :func:`plane_statistics` -- a learned plane orientation: the angles between the learned plane
  normal, the light's normal and the shading normal over the held-out pixels.

Shapes: P pixels, S samples per pixel, L lights, C grid cells.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
from torch import Tensor

from mislab.techniques.geometry import LightHits, ShadingPoints
from mislab.techniques.learned import LearnedPlaneSampler
from mislab.techniques.light_selection import nomax_table

__all__ = ["SelectionStatistics", "occlusion_of_strongest", "selection_statistics", "plane_angles",
           "plane_statistics"]


def occlusion_of_strongest(f_train: Tensor, hits: LightHits, strongest_per_pixel: Tensor, cells: Tensor,
                           cell_count: int) -> tuple[Tensor, Tensor]:
    """Per cell: the fraction of training samples that hit the cell's strongest light with f = 0
    (occluded), and the number of samples on that light. f_train [P, S]; hits.hit [P, S, L];
    strongest_per_pixel [P] (the strongest light of each pixel's cell); cells [P]. Returns ([C], [C])."""
    on_strongest = hits.hit.gather(-1, strongest_per_pixel[:, None, None].expand(-1, hits.hit.shape[1], 1))[..., 0]
    blocked = on_strongest & (f_train <= 0)
    total = torch.zeros(cell_count, dtype=torch.float64).index_add_(0, cells, on_strongest.sum(-1).double())
    occluded = torch.zeros(cell_count, dtype=torch.float64).index_add_(0, cells, blocked.sum(-1).double())
    rate = torch.where(total > 0, occluded / total.clamp_min(1), torch.zeros_like(total))
    return rate, total


@dataclasses.dataclass(frozen=True)
class SelectionStatistics:
    """summary: the figures of metrics.json ``design.learned``; tables: learned.json's arrays
    (``table``, ``trained_table`` [C, L], ``strongest_light``, ``strongest_occlusion_rate`` [C]);
    the chart's points over the cells with training samples: ``trained_p``, ``learned_p`` (the
    probability of the strongest light) and ``occlusion``."""

    summary: dict[str, Any]
    tables: dict[str, Any]
    trained_p: Tensor
    learned_p: Tensor
    occlusion: Tensor


def selection_statistics(table: Tensor, trained: Tensor, f_train: Tensor, hits: LightHits,
                         cells: Tensor) -> SelectionStatistics:
    """Statistics of a learned table [C, L] against the Trained table [C, L] (same grid), from the
    training samples (f_train [P, S], hits [P, S, L], the training pixels' cells [P])."""
    with torch.no_grad():
        table = table.double()
        base = trained.double()
        strongest = base.argmax(-1)
        cell_ids = torch.arange(base.shape[0])
        occlusion, samples_on_strongest = occlusion_of_strongest(f_train, hits, strongest[cells], cells, base.shape[0])
        used = samples_on_strongest > 0
        learned_p = table[cell_ids, strongest]
        trained_p = base[cell_ids, strongest]
        nomax_rows = nomax_table(base)
        weights = samples_on_strongest / samples_on_strongest.sum().clamp_min(1)

        def distance(first: Tensor, second: Tensor) -> float:
            """Total-variation distance of two tables, averaged over cells weighted by training samples."""
            return float((0.5 * (first - second).abs().sum(-1) * weights).sum())

        shadowed = used & (occlusion > 0.5)
        lit = used & (occlusion < 0.1)

        def mean(values: Tensor, where: Tensor) -> float | None:
            return float(values[where].mean()) if bool(where.any()) else None

        summary = {
            "cells_with_training_samples": int(used.sum()),
            "tv_distance_learned_to_nomax": distance(table, nomax_rows),
            "tv_distance_learned_to_trained": distance(table, base),
            "tv_distance_learned_to_uniform": distance(table, torch.full_like(table, 1.0 / table.shape[1])),
            "tv_distance_nomax_to_trained": distance(nomax_rows, base),
            "cells_strongest_mostly_occluded": int(shadowed.sum()),
            "cells_strongest_mostly_visible": int(lit.sum()),
            "mean_learned_over_trained_strongest_occluded_cells": mean(learned_p / trained_p, shadowed),
            "mean_learned_over_trained_strongest_visible_cells": mean(learned_p / trained_p, lit),
            "mean_learned_strongest_probability_occluded_cells": mean(learned_p, shadowed),
            "mean_trained_strongest_probability_occluded_cells": mean(trained_p, shadowed),
        }
        tables = {"table": table.tolist(), "trained_table": base.tolist(), "strongest_light": strongest.tolist(),
                  "strongest_occlusion_rate": occlusion.tolist()}
    return SelectionStatistics(summary, tables, trained_p[used], learned_p[used], occlusion[used])


def plane_angles(sampler: LearnedPlaneSampler, points: ShadingPoints) -> Tensor:
    """[P] degrees between the sampler's plane normal and the shading normal at the points."""
    with torch.no_grad():
        return torch.rad2deg(sampler.angle_to_shading_normal(points)).double()


def plane_statistics(sampler: LearnedPlaneSampler, points: ShadingPoints, initial_angles: Tensor,
                     initial_fraction: float) -> tuple[dict[str, Any], Tensor, Tensor]:
    """(summary, learned angles [P], light angles [P]) of a learned plane orientation over the
    held-out points: mean angle of the learned plane normal to the shading normal (now and at the
    start, ``initial_angles`` [P]), of the light's normal to the shading normal, and the same over
    the pixels whose surface is tilted more than 10 degrees from the light."""
    angles = plane_angles(sampler, points)
    with torch.no_grad():
        light_angle = torch.rad2deg(torch.arccos((sampler.light_facing_normal(points) * points.normal)
                                                 .sum(-1).clamp(-1, 1)))
    tilted = light_angle > 10.0
    any_tilted = bool(tilted.any())
    summary = {
        "fraction": sampler.fraction.detach().tolist(),
        "initial_fraction": initial_fraction,
        "mean_angle_to_shading_normal_deg": float(angles.mean()),
        "mean_angle_to_shading_normal_initial_deg": float(initial_angles.mean()),
        "mean_angle_light_normal_to_shading_normal_deg": float(light_angle.mean()),
        "mean_angle_to_shading_normal_deg_tilted_pixels": float(angles[tilted].mean()) if any_tilted else None,
        "mean_angle_light_normal_to_shading_normal_deg_tilted_pixels":
            float(light_angle[tilted].mean()) if any_tilted else None,
        "tilted_pixels": int(tilted.sum()),
    }
    return summary, angles, light_angle
