"""Evaluating a scene design: its methods on the held-out pixels, through the experiments layer.

The design config is a rendering experiment config (:mod:`mislab.design.config`), so the
evaluation is the rendering run's own (:func:`mislab.experiments.runner.evaluate`) restricted to
the held-out pixels (:meth:`~mislab.experiments.runner.Experiment.use_points`): every method of
``methods`` at the main budget on the SAME fresh samples where methods share techniques and
counts, the sample groups seeded by the experiment (not by the design's generator), the errors
against the scene's independent reference (the reference cache of :mod:`mislab.scenes.reference`),
the equal-time pass, the ladder, images, weight maps and charts. The learned technique is the
instance the run trained (the experiment's own, :meth:`~mislab.experiments.runner.Experiment.techniques`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from mislab.experiments.runner import Experiment, evaluate

__all__ = ["evaluate_held_out"]


def evaluate_held_out(experiment: Experiment, held_out: Tensor, out: Path) -> dict[str, Any]:
    """Render and measure every method on the shading points ``held_out`` ([P'] long indices into the
    experiment's view), writing images, maps and charts into ``out``; returns the evaluation keys of
    a rendering metrics.json (:func:`mislab.experiments.runner.evaluate`). No gradients are kept (the
    learned parameters require grad; the renders do not need it)."""
    experiment.use_points(held_out)
    with torch.no_grad():
        return evaluate(experiment, out)
