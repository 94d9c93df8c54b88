"""Every chart mislab draws (matplotlib, Agg backend): one module, one style, PNG files written atomically.

Every function takes plain arrays, numbers and labels (never a run's objects) and writes one PNG
through :func:`mislab.outputs.atomic_write` at 110 dpi with a tight bounding box; it returns the path.

Generic (rendering runs, and design runs evaluated as rendering runs):

- :func:`line_chart`       series of (x, y) points, optional log axes, optional hollow markers
- :func:`bar_chart`        grouped bars (categories x series), optional log axis
- :func:`diverging_maps`   false-colour panels of signed maps centred on 0 (e.g. MIS weights)
- :func:`scalar_map`       one scalar image with a colour bar (e.g. relative error, log scale)

The 1-D lab (``mislab run`` of a ``problem`` config; the data come from :mod:`mislab.lab1d.run`):

- :func:`oned_problem`     the paper's Fig. 2 row: f and the pdfs, then the weights of each strategy
- :func:`oned_difference`  Fig. 3: f - g with g = sum_k alpha_k p_k
- :func:`oned_variances`   exact one-iteration variance of every strategy, with Veach's floor
- :func:`oned_convergence` Fig. 5: MSE, signed bias and mean |error| against K

Technique design (``mislab design``):

- :func:`objective_history` the training objective per Adam step
- :func:`oned_techniques`   the 1-D fixed and learned densities over the integrands
- :func:`selection_factors` learned vs Trained probability of each cell's strongest light
- :func:`objective_scan`    the training objective along a global plane fraction t
- :func:`plane_angles`      learned plane normal vs light normal, per held-out pixel
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm, TwoSlopeNorm  # noqa: E402

from mislab.outputs import atomic_write  # noqa: E402

__all__ = ["line_chart", "bar_chart", "diverging_maps", "scalar_map", "oned_problem", "oned_difference",
           "oned_variances", "oned_convergence", "objective_history", "oned_techniques", "selection_factors",
           "objective_scan", "plane_angles"]


def _save(figure, path: Path) -> Path:
    """Write ``figure`` as PNG (110 dpi, tight bounding box) atomically and close it."""
    try:
        return atomic_write(path, lambda temporary: figure.savefig(temporary, format="png", dpi=110,
                                                                   bbox_inches="tight"))
    finally:
        plt.close(figure)


def line_chart(path: Path, series: Sequence[dict], xlabel: str, ylabel: str, title: str = "",
               logx: bool = True, logy: bool = True) -> Path:
    """Write a line chart.

    series: dicts with ``label``, ``x``, ``y`` (equal-length sequences; None/NaN/non-positive on a
    log axis are dropped), optional ``hollow`` (bools per point: drawn as open markers, e.g.
    "not significant"), ``linestyle``, ``marker``, ``color``.
    """
    figure, axes = plt.subplots(figsize=(6.4, 4.4))
    axes.set_prop_cycle(color=[plt.get_cmap("tab10")(i) for i in range(10)],
                        linestyle=["-", "-", "-", "-", "-", "--", "--", "--", "--", "--"])
    all_x: set[float] = set()
    for entry in series:
        x = np.asarray([np.nan if v is None else v for v in entry["x"]], dtype=float)
        y = np.asarray([np.nan if v is None else v for v in entry["y"]], dtype=float)
        keep = np.isfinite(x) & np.isfinite(y)
        if logx:
            keep &= x > 0
        if logy:
            keep &= y > 0
        if not keep.any():
            continue
        line, = axes.plot(x[keep], y[keep], linestyle=entry.get("linestyle", "-"), marker=entry.get("marker", "o"),
                          color=entry.get("color"), label=entry["label"], markersize=5)
        hollow = entry.get("hollow")
        if hollow is not None:
            hollow = np.asarray(hollow, dtype=bool)[keep]
            if hollow.any():
                axes.plot(x[keep][hollow], y[keep][hollow], linestyle="none", marker=entry.get("marker", "o"),
                          color=line.get_color(), markerfacecolor="white", markeredgecolor=line.get_color(),
                          markersize=5)
        all_x.update(float(v) for v in x[keep])
    if logx:
        axes.set_xscale("log")
        if all_x and len(all_x) <= 12 and all(v == int(v) for v in all_x):
            # integer x (sample counts): plain tick labels at the data values
            axes.set_xticks(sorted(all_x))
            axes.set_xticklabels([str(int(v)) for v in sorted(all_x)])
            axes.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    if logy:
        axes.set_yscale("log")
    axes.set_xlabel(xlabel)
    axes.set_ylabel(ylabel)
    if title:
        axes.set_title(title)
    axes.grid(True, which="both", alpha=0.3)
    if axes.get_legend_handles_labels()[0]:
        axes.legend(fontsize=8)
    return _save(figure, path)


def bar_chart(path: Path, categories: Sequence[str], series: dict[str, Sequence[float | None]], ylabel: str,
              title: str = "", logy: bool = False) -> Path:
    """Grouped bars: ``series[name][j]`` is the bar of series ``name`` in category ``categories[j]``.

    Missing values (None/NaN) are left empty and marked 'n/a'.
    """
    figure, axes = plt.subplots(figsize=(max(6.4, 1.2 * len(categories) * max(1, len(series)) / 2), 4.4))
    width = 0.8 / max(1, len(series))
    positions = np.arange(len(categories))
    for index, (name, values) in enumerate(series.items()):
        values = np.asarray([np.nan if v is None else v for v in values], dtype=float)
        offsets = positions + (index - (len(series) - 1) / 2) * width
        shown = np.where(np.isfinite(values) & ((values > 0) | (not logy)), values, np.nan)
        axes.bar(offsets, shown, width=width, label=name)
        for offset, value in zip(offsets, shown):
            if not np.isfinite(value):
                axes.text(offset, axes.get_ylim()[0], "n/a", ha="center", va="bottom", fontsize=7, rotation=90)
    axes.set_xticks(positions)
    axes.set_xticklabels(categories, rotation=20, ha="right", fontsize=8)
    if logy:
        axes.set_yscale("log")
    axes.set_ylabel(ylabel)
    if title:
        axes.set_title(title)
    axes.grid(True, axis="y", which="both", alpha=0.3)
    axes.legend(fontsize=8)
    return _save(figure, path)


def diverging_maps(path: Path, maps: np.ndarray, titles: Sequence[str], valid: np.ndarray | None = None,
                   limit: float | None = None, suptitle: str = "", cmap: str = "RdBu") -> Path:
    """False-colour panels of signed maps ``maps [H, W, N]`` with a diverging colormap centred on 0.

    Limits are symmetric [-limit, limit] (default: the 95th percentile of |map| clipped to [1, 3], so
    a few extreme pixels do not wash out the range; values beyond saturate) so negative values
    (e.g. optimal MIS weights, Eq. 13) are visible. Pixels where ``valid`` is False are grey.
    """
    maps = np.asarray(maps, dtype=float)
    if maps.ndim != 3 or maps.shape[-1] != len(titles):
        raise ValueError(f"maps: expected [H, W, {len(titles)}], got {maps.shape}")
    mask = np.ones(maps.shape[:2], dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    if limit is None:
        values = np.abs(maps[mask]) if mask.any() else np.zeros(1)
        limit = min(3.0, max(1.0, float(np.percentile(values, 95)) if values.size else 1.0))
    norm = TwoSlopeNorm(vcenter=0.0, vmin=-limit, vmax=limit)
    count = maps.shape[-1]
    figure, axes = plt.subplots(1, count, figsize=(3.6 * count, 3.2), squeeze=False)
    colormap = matplotlib.colormaps[cmap].with_extremes(bad="0.6")
    image = None
    for index in range(count):
        shown = np.ma.masked_array(maps[..., index], mask=~mask)
        image = axes[0, index].imshow(shown, cmap=colormap, norm=norm, interpolation="nearest")
        axes[0, index].set_title(titles[index], fontsize=9)
        axes[0, index].axis("off")
    figure.colorbar(image, ax=axes.ravel().tolist(), shrink=0.85)
    if suptitle:
        figure.suptitle(suptitle, fontsize=10)
    return _save(figure, path)


def scalar_map(path: Path, values: np.ndarray, title: str = "", valid: np.ndarray | None = None,
               log: bool = True, cmap: str = "magma", vmin: float | None = None, vmax: float | None = None) -> Path:
    """One scalar image ``values [H, W]`` with a colour bar; log colour scale by default."""
    values = np.asarray(values, dtype=float)
    mask = np.isfinite(values) if valid is None else (np.asarray(valid, dtype=bool) & np.isfinite(values))
    colormap = matplotlib.colormaps[cmap].with_extremes(bad="0.6")
    if log:
        positive = values[mask & (values > 0)]
        low = vmin if vmin is not None else (float(np.percentile(positive, 1)) if positive.size else 1e-6)
        high = vmax if vmax is not None else (float(np.percentile(positive, 99.5)) if positive.size else 1.0)
        high = max(high, low * 10)
        norm = LogNorm(vmin=low, vmax=high)
        shown = np.ma.masked_array(np.clip(values, low, high), mask=~mask)
    else:
        norm = None
        shown = np.ma.masked_array(values, mask=~mask)
    figure, axes = plt.subplots(figsize=(5.2, 4.0))
    image = axes.imshow(shown, cmap=colormap, norm=norm, vmin=None if log else vmin, vmax=None if log else vmax,
                        interpolation="nearest")
    axes.axis("off")
    if title:
        axes.set_title(title, fontsize=9)
    figure.colorbar(image, ax=axes, shrink=0.85)
    return _save(figure, path)


# ============================================================================================ 1-D lab
def oned_problem(path: Path, x: np.ndarray, f: np.ndarray, pdfs: np.ndarray, labels: Sequence[str],
                 panels: Sequence[tuple[str, np.ndarray | None]], suptitle: str) -> Path:
    """The 1-D problem and its weights (paper Fig. 2, one row).

    x: [Q] nodes; f: [Q] integrand; pdfs: [Q, N] technique densities; labels: N names; panels: one
    (title, weights) per panel -- weights None draws f and the pdfs, else [Q, N] weights of each
    technique (NaN where not shown).
    """
    figure, axes = plt.subplots(1, len(panels), figsize=(19, 3.4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for axis, (title, weights) in zip(axes, panels):
        if weights is None:
            axis.plot(x, f, color="black", lw=2, label="f")
            for i, label in enumerate(labels):
                axis.plot(x, pdfs[:, i], color=colours[i % len(colours)], label=label)
            axis.legend(fontsize=8)
        else:
            for i, label in enumerate(labels):
                axis.plot(x, weights[:, i], color=colours[i % len(colours)], label=f"w {label}")
            axis.axhline(0.0, color="grey", lw=0.5)
        axis.set_title(title, fontsize=9)
        axis.set_xlabel("x")
    figure.suptitle(suptitle, fontsize=10)
    return _save(figure, path)


def oned_difference(path: Path, x: np.ndarray, f: np.ndarray, difference: np.ndarray, title: str) -> Path:
    """f - g over x (paper Fig. 3), with f faint behind it. x, f, difference: [Q]."""
    figure, axis = plt.subplots(figsize=(6, 3.6))
    axis.plot(x, difference, color="tab:red", label="f - g")
    axis.plot(x, f, color="black", lw=0.8, alpha=0.5, label="f")
    axis.axhline(0.0, color="grey", lw=0.5)
    axis.set_title(title, fontsize=9)
    axis.set_xlabel("x")
    axis.legend(fontsize=8)
    return _save(figure, path)


def oned_variances(path: Path, labels: Sequence[str], values: Sequence[float], floor: float) -> Path:
    """Bars of the exact one-iteration variance per strategy (non-finite: no bar), log y, and
    Veach's non-negative floor ``floor`` as a dashed line."""
    finite = [v if isinstance(v, float) and v < float("inf") else float("nan") for v in values]
    figure, axis = plt.subplots(figsize=(max(6, 0.9 * len(labels)), 3.6))
    axis.bar(range(len(labels)), finite, color="tab:blue")
    axis.axhline(floor, color="tab:red", ls="--", label=f"Veach floor V_bal - bound = {floor:.3g}")
    axis.set_xticks(range(len(labels)), labels, rotation=30, ha="right", fontsize=8)
    axis.set_yscale("log")
    axis.set_ylabel("exact variance (one iteration)")
    axis.legend(fontsize=8)
    return _save(figure, path)


def oned_convergence(path: Path, iterations: Sequence[int], series: Sequence[dict[str, Any]], optimal: float,
                     balance: float, asymptotic: Sequence[tuple[str, float]], replicas: int, title: str) -> Path:
    """Empirical MSE against K with the exact V_opt / K and V_bal / K lines (left); for the methods
    with ``bias`` the signed bias |mean error| +- 2 standard errors with a 1/K guide (middle) and the
    mean |error| with the Gaussian reference sqrt(2 V_opt / (pi K)) (right; paper footnote 5).

    series: per method ``label``, ``dashed`` (bool), ``mse`` [per K], and optionally ``bias``,
    ``bias_bars`` (2 standard errors) and ``mean_absolute_error`` [per K]; asymptotic: (method label,
    leading-order constant V) of methods whose MSE tends to V / K with V != V_opt (Direct-uncorrelated:
    2 V_bal - V_opt), each drawn as a dotted V / K line.
    """
    figure, (left, right, third) = plt.subplots(1, 3, figsize=(17, 4.4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ks = np.asarray(iterations, dtype=np.float64)
    bias_starts: list[float] = []
    for index, entry in enumerate(series):
        style = "--" if entry["dashed"] else "-"
        colour = colours[index % len(colours)]
        left.plot(iterations, entry["mse"], style, marker="o", ms=3, color=colour, label=entry["label"])
        if entry.get("bias") is not None:
            bias_starts.append(entry["bias"][0])
            right.errorbar(iterations, entry["bias"], yerr=entry["bias_bars"], fmt="o" + style, ms=3, color=colour,
                           capsize=2, label=f"|bias| {entry['label']}")
            third.plot(iterations, entry["mean_absolute_error"], style, marker="o", ms=3, color=colour,
                       label=entry["label"])
    if optimal > 0:
        left.plot(iterations, optimal / ks, color="black", lw=1.5, label="exact V_opt / K")
    left.plot(iterations, balance / ks, color="grey", lw=1, ls="-.", label="exact V_bal / K")
    for label, reference in asymptotic:
        left.plot(iterations, reference / ks, color="black", lw=1, ls=":", label=f"{reference:.3g} / K: {label}, "
                                                                                  "leading order")
    left.set_xscale("log")
    left.set_yscale("log")
    left.set_xlabel("iterations K")
    left.set_ylabel(f"MSE over {replicas} replicas")
    left.legend(fontsize=7)
    if bias_starts:
        anchor = max(bias_starts[0], 1e-12)
        right.plot(iterations, anchor / ks, color="black", lw=1, label="1/K guide")
        right.set_xscale("log")
        right.set_yscale("log")
        right.set_xlabel("iterations K")
        right.set_ylabel("signed bias: |mean error| +- 2 SE")
        right.legend(fontsize=7)
        third.plot(iterations, np.sqrt(optimal / ks) * (2 / np.pi) ** 0.5, color="black", lw=1.5,
                   label="E|error| of N(0, V_opt/K)")
        third.set_xscale("log")
        third.set_yscale("log")
        third.set_xlabel("iterations K")
        third.set_ylabel("mean |error| over replicas (paper footnote 5)")
        third.legend(fontsize=7)
    else:
        third.set_visible(False)
        right.set_visible(False)
    figure.suptitle(title, fontsize=10)
    return _save(figure, path)


# ============================================================================================ design
def objective_history(path: Path, histories: dict[str, Sequence[float]], title: str = "design objective") -> Path:
    """The objective against the Adam step for each named history (log y when all are positive)."""
    figure, axis = plt.subplots(figsize=(6, 4))
    for label, history in histories.items():
        axis.plot(range(len(history)), history, label=label)
    if all(min(h) > 0 for h in histories.values() if h):
        axis.set_yscale("log")
    axis.set_xlabel("Adam step")
    axis.set_ylabel("estimated variance (training samples)")
    axis.set_title(title)
    axis.legend()
    return _save(figure, path)


def oned_techniques(path: Path, x: np.ndarray, integrands: np.ndarray, densities: Sequence[tuple[str, str, np.ndarray]]
                    ) -> Path:
    """1-D design: integrands [R, Q] (grey, each scaled to its maximum) and densities over x [Q], one
    (label, line style, values [Q]) each (fixed techniques dashed, learned ones solid)."""
    figure, axis = plt.subplots(figsize=(7, 4))
    for row in integrands:
        peak = row.max()
        axis.plot(x, row / peak if peak > 0 else np.full_like(row, np.nan), color="0.75", lw=0.8)   # f = 0: no line
    for label, style, values in densities:
        axis.plot(x, values, style, label=label)
    axis.set_xlabel("x")
    axis.set_ylabel("pdf (integrands grey, scaled)")
    axis.legend()
    return _save(figure, path)


def selection_factors(path: Path, trained: np.ndarray, learned: np.ndarray, occlusion: np.ndarray, title: str
                      ) -> Path:
    """Per grid cell: learned against Trained probability of the cell's strongest light, coloured by
    the training occlusion rate of that light (all [C])."""
    figure, axis = plt.subplots(figsize=(5.5, 4.5))
    scatter = axis.scatter(trained, learned, c=occlusion, cmap="viridis", vmin=0, vmax=1, s=14)
    axis.plot([0, 1], [0, 1], color="0.6", lw=0.8, label="learned = Trained")
    axis.set_xlabel("Trained: P(strongest light | cell)")
    axis.set_ylabel("learned: P(strongest light | cell)")
    axis.set_title(title)
    figure.colorbar(scatter, label="training occlusion rate of the strongest light")
    axis.legend(loc="upper left")
    return _save(figure, path)


def objective_scan(path: Path, scan: dict[float, float], title: str) -> Path:
    """The training objective at the scanned values of a global plane fraction t."""
    figure, axis = plt.subplots(figsize=(5.5, 4))
    axis.plot(list(scan), list(scan.values()), "o-")
    axis.axvline(0.0, color="0.6", lw=0.8)
    axis.axvline(1.0, color="k", lw=0.8)
    axis.set_xlabel("global fraction t (0 = Uniform area, 1 = Parallel)")
    axis.set_ylabel("training objective (mean optimal variance)")
    axis.set_title(title)
    return _save(figure, path)


def plane_angles(path: Path, light_angle: np.ndarray, learned_angle: np.ndarray, title: str) -> Path:
    """Per pixel [P]: angle(learned plane normal, shading normal) against angle(light normal,
    shading normal), degrees, with the Uniform-area and Parallel lines."""
    figure, axis = plt.subplots(figsize=(5.5, 4.5))
    axis.scatter(light_angle, learned_angle, s=3, alpha=0.4)
    top = float(max(light_angle.max(), learned_angle.max(), 1.0))
    axis.plot([0, top], [0, top], color="0.6", lw=0.8, label="Uniform area (plane parallel to light)")
    axis.plot([0, top], [0, 0], color="k", lw=0.8, label="Parallel (plane parallel to surface)")
    axis.set_xlabel("angle(light normal, shading normal) [deg]")
    axis.set_ylabel("angle(learned plane normal, shading normal) [deg]")
    axis.set_title(title)
    axis.legend()
    return _save(figure, path)
