"""Training a learned technique (paper Sec. 8.3 generalized): Adam on an importance-weighted variance.

* :func:`fit` -- Adam on any scalar objective, with a progress bar and NaN/inf checks;
* the scene designs' training problem, all in SOLID ANGLE at the shading point: the pixel split
  (:func:`split_pixels`), the fixed training set (:func:`sample_training_set`: directions from the
  equal-count proposal mixture q = mean_c p_c, the integrand f there), and the objectives of the
  two learned techniques (:func:`selection_objective`, :func:`plane_objective`): the summed estimated
  variance (:func:`mislab.design.objective.variance_objective`) of [fixed ..., learned] with one sample
  each per iteration, divided by the number of training pixels.

Shapes: P training pixels, S samples per pixel, L lights, F fixed techniques.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Iterable, Sequence

import torch
from torch import Tensor
from tqdm import tqdm

from mislab.config import ConfigError
from mislab.design.objective import reduce_channels, variance_objective
from mislab.scenes.integrand import IntegrandScene, evaluate_direct_integrand
from mislab.techniques.geometry import LightHits, ShadingPoints, intersect_lights
from mislab.techniques.learned import LearnedGridSelection, LearnedPlaneSampler, effective_selection
from mislab.techniques.light_selection import LightTechnique

__all__ = ["fit", "split_pixels", "check_split", "TrainingSet", "sample_training_set", "SelectionProblem",
           "selection_objective", "plane_objective"]


def fit(objective: Callable[[], Tensor], parameters: Iterable[torch.nn.Parameter], steps: int,
        learning_rate: float, description: str = "design", show_progress: bool = True) -> list[float]:
    """Minimise the scalar ``objective()`` over ``parameters`` with Adam for ``steps`` steps.

    Returns the objective value at every step (before that step's update), length ``steps + 1``
    (the last entry is the value after the final update). A non-finite objective or gradient
    raises FloatingPointError naming the step, so a broken design never trains silently.
    """
    if steps < 0:
        raise ValueError(f"steps: expected >= 0, got {steps}")
    if learning_rate <= 0:
        raise ValueError(f"learning_rate: expected > 0, got {learning_rate}")
    parameters = [p for p in parameters if p.requires_grad]
    if steps > 0 and not parameters:
        raise ValueError("parameters: nothing to train (no parameter requires grad)")
    optimizer = torch.optim.Adam(parameters, lr=learning_rate) if parameters else None
    history: list[float] = []
    bar = tqdm(range(steps), desc=description, disable=not show_progress, leave=False)
    for step in bar:
        optimizer.zero_grad()
        value = objective()
        if not torch.isfinite(value):
            raise FloatingPointError(f"objective is not finite at step {step}: {float(value)}")
        value.backward()
        for parameter in parameters:
            if parameter.grad is not None and not bool(torch.isfinite(parameter.grad).all()):
                raise FloatingPointError(f"gradient is not finite at step {step}")
        optimizer.step()
        history.append(float(value.detach()))
        bar.set_postfix(objective=f"{history[-1]:.4g}")
    with torch.no_grad():
        history.append(float(objective()))
    return history


# ------------------------------------------------------------------------------------------ pixels
def split_pixels(count: int, fraction: float, max_training: int, max_held_out: int,
                 generator: torch.Generator) -> tuple[Tensor, Tensor]:
    """A random split of ``count`` shading points: (training [<= max_training], held-out
    [<= max_held_out]) long indices; the first ``round(fraction * count)`` of a random permutation
    are the training candidates, the rest the held-out ones (disjoint)."""
    order = torch.randperm(count, generator=generator)
    cut = int(round(fraction * count))
    return order[:cut][:max_training], order[cut:][:max_held_out]


def check_split(shading: int, training: int, held_out: int, width: int, height: int) -> None:
    """ConfigError before training when the image has too few shading points for both pixel sets."""
    if training < 1 or held_out < 2:
        raise ConfigError(f"config: key 'training.pixel_fraction': the {shading} shading points of the "
                          f"{width}x{height} image split into {training} training and {held_out} held-out pixels; "
                          "the design needs >= 1 and >= 2 (a larger image or a pixel_fraction nearer 0.5)")


# ------------------------------------------------------------------------------------------ training set
@dataclasses.dataclass(frozen=True)
class TrainingSet:
    """The fixed training samples: directions [P, S, 3] (unit), f [P, S] (channel mean of the RGB
    integrand), q [P, S] the proposal mixture's solid-angle density at the directions."""

    directions: Tensor
    f: Tensor
    q: Tensor

    @property
    def samples_per_pixel(self) -> int:
        return int(self.directions.shape[1])


def sample_training_set(scene: IntegrandScene, points: ShadingPoints, proposal: Sequence, samples_per_pixel: int,
                        generator: torch.Generator, chunk: int) -> TrainingSet:
    """Directions from the equal-count proposal mixture (``samples_per_pixel // len(proposal)`` from
    each technique, at least 1), q = mean_c p_c, and f there; in chunks of ``chunk`` pixels (the
    draws depend on the chunking: the generator is consumed chunk by chunk)."""
    per_component = max(1, samples_per_pixel // len(proposal))
    parts: dict[str, list[Tensor]] = {"directions": [], "f": [], "q": []}
    for start in range(0, points.count, chunk):
        sub = points.index(slice(start, min(points.count, start + chunk)))
        directions = torch.cat([t.sample(sub, per_component, generator) for t in proposal], 1)   # [p, S, 3]
        q = torch.stack([t.pdf(sub, directions) for t in proposal], -1).mean(-1)                 # [p, S]
        f = reduce_channels(evaluate_direct_integrand(scene, sub, directions))                   # [p, S]
        parts["directions"].append(directions)
        parts["f"].append(f)
        parts["q"].append(q)
    return TrainingSet(**{key: torch.cat(value, 0) for key, value in parts.items()})


# ------------------------------------------------------------------------------------------ objectives
@dataclasses.dataclass(frozen=True)
class SelectionProblem:
    """What the light-selection objective precomputes (fixed during training): the ray/light hits
    of the training directions (LightHits, [P, S, L] fields), every light's point-sampling pdf there
    ``per_light`` [P, S, L], the samplable lights ``can_sample`` [P, L], the fixed techniques' pdfs
    ``fixed_pdf`` [P, S, F] and the training pixels' grid cells ``cells`` [P]."""

    hits: LightHits
    per_light: Tensor
    can_sample: Tensor
    fixed_pdf: Tensor
    cells: Tensor


def _fixed_pdf(fixed: Sequence, points: ShadingPoints, directions: Tensor) -> Tensor:
    return torch.stack([t.pdf(points, directions) for t in fixed], -1)                         # [P, S, F]


def selection_objective(learned: LightTechnique, fixed: Sequence, points: ShadingPoints, data: TrainingSet,
                        objective: str) -> tuple[Callable[[], Tensor], SelectionProblem]:
    """The objective of a learned light selection (its per-cell table), and what it precomputed.

    learned: a LightTechnique whose ``selection`` is a :class:`LearnedGridSelection`; the learned pdf
    is sum_l P_eff(l | cell) p_l(w) with P_eff the table row restricted to the samplable lights
    (:func:`effective_selection`) and p_l the point sampler's per-light pdfs (fixed).
    """
    sampler, selection = learned.point_sampler, learned.selection
    if not isinstance(selection, LearnedGridSelection):
        raise TypeError(f"learned: expected a LightTechnique with a LearnedGridSelection, got "
                        f"{type(selection).__name__}")
    with torch.no_grad():
        hits = intersect_lights(points.position, data.directions, sampler.lights_for(points))
        problem = SelectionProblem(hits=hits, per_light=sampler.pdf_per_light(points, data.directions, hits),
                                   can_sample=sampler.can_sample(points),
                                   fixed_pdf=_fixed_pdf(fixed, points, data.directions),
                                   cells=selection.cell_index(points.position))
    counts = [1] * (len(fixed) + 1)
    dtype = points.position.dtype

    def value() -> Tensor:
        probabilities = effective_selection(selection.table.to(dtype)[problem.cells], problem.can_sample)  # [P, L]
        learned_pdf = (problem.per_light * probabilities[:, None, :]).sum(-1)                            # [P, S]
        pdf = torch.cat([problem.fixed_pdf, learned_pdf.unsqueeze(-1)], -1)
        return variance_objective(objective, data.f, pdf, data.q, counts).sum() / points.count

    return value, problem


def plane_objective(learned: LightTechnique, fixed: Sequence, points: ShadingPoints, data: TrainingSet,
                    objective: str) -> Callable[[], Tensor]:
    """The objective of a learned plane orientation (the fractions t of a :class:`LearnedPlaneSampler`).

    learned: a LightTechnique whose ``point_sampler`` is a LearnedPlaneSampler; its selection is fixed;
    the per-light pdfs and the samplable lights are recomputed at every step (they depend on t).
    """
    sampler, selection = learned.point_sampler, learned.selection
    if not isinstance(sampler, LearnedPlaneSampler):
        raise TypeError(f"learned: expected a LightTechnique with a LearnedPlaneSampler, got {type(sampler).__name__}")
    with torch.no_grad():
        hits = intersect_lights(points.position, data.directions, sampler.lights_for(points))
        fixed_pdf = _fixed_pdf(fixed, points, data.directions)
        selected = selection.probabilities(points)
    counts = [1] * (len(fixed) + 1)

    def value() -> Tensor:
        probabilities = effective_selection(selected, sampler.can_sample(points))
        per_light = sampler.pdf_per_light(points, data.directions, hits)                         # [P, S, L]
        learned_pdf = (per_light * probabilities[:, None, :]).sum(-1)
        pdf = torch.cat([fixed_pdf, learned_pdf.unsqueeze(-1)], -1)
        return variance_objective(objective, data.f, pdf, data.q, counts).sum() / points.count

    return value
