"""Adam on a design objective, with a tqdm progress bar and a PNG chart of the objective per step."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterable

import torch
from torch import Tensor
from tqdm import tqdm

__all__ = ["fit", "plot_history"]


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


def plot_history(histories: dict[str, list[float]], path: Path, title: str = "design objective") -> Path:
    """Chart objective against step (log y when positive) for each named history; writes a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6, 4))
    for label, history in histories.items():
        axis.plot(range(len(history)), history, label=label)
    if all(min(h) > 0 for h in histories.values() if h):
        axis.set_yscale("log")
    axis.set_xlabel("Adam step")
    axis.set_ylabel("estimated variance (training samples)")
    axis.set_title(title)
    axis.legend()
    figure.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path
