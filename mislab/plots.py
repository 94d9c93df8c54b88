"""Shared chart helpers (matplotlib, Agg backend, PNG files written atomically).

Generic: every helper takes plain arrays and labels, so 1-D lab, design and rendering
experiments can all use them.

- :func:`line_chart`       series of (x, y) points, optional log axes, optional hollow markers
- :func:`bar_chart`        grouped bars (categories x series), optional log axis
- :func:`diverging_maps`   false-colour panels of signed maps centred on 0 (e.g. MIS weights)
- :func:`scalar_map`       one scalar image with a colour bar (e.g. relative error, log scale)
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm, TwoSlopeNorm  # noqa: E402


def _save(figure, path: Path) -> Path:
    from mislab.imageio import atomic_write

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
