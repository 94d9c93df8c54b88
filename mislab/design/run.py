"""``mislab design CONFIG``: validate a design config, train, save, evaluate (paper Sec. 8.3 generalized).

The top-level key ``design`` selects the problem (:mod:`mislab.design.config`):
- ``oned``: a learned 1-D mixture added to fixed 1-D techniques, evaluated by exact quadrature
  (:mod:`mislab.design.run_oned`);
- ``light_selection``: a learned per-cell light selection next to Trained (NoMax rediscovered);
- ``plane_orientation``: a plane-projection light sampler with a learned plane orientation next
  to Spherical (Parallel rediscovered). Both scene designs (:mod:`mislab.design.run_scene`) are
  evaluated on held-out pixels through the experiments layer, like a rendering run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from mislab.design.config import KINDS, OneDDesignConfig, parse_design_config
from mislab.design.run_oned import run_oned
from mislab.design.run_scene import run_scene_design
from mislab.outputs import read_json, write_json
from mislab.runs import run_info, staged_run

__all__ = ["KINDS", "run_config"]


def run_config(raw: dict[str, Any], out: Path, overwrite: bool = False, resume: bool = False,
               show_progress: bool | None = None, announce_kept: bool = True) -> dict:
    """Validate ``raw`` (a parsed YAML mapping), run the design, write outputs into ``out``; returns metrics.

    The folder is all or nothing (:func:`mislab.runs.staged_run`, run kind ``design/<design>``,
    ``run_info.json`` first (:func:`mislab.runs.run_info`: versions, commit, plugins), completion
    marker ``run.complete.json`` written last); a non-empty ``out`` raises
    :class:`mislab.runs.RunFolderError` unless ``overwrite`` or ``resume`` (a complete run of the
    same config is kept and its metrics returned; ``announce_kept``: log that it was). Config errors
    are raised before ``out`` is touched. show_progress: the progress bars of training and rendering
    (None: the config's ``show_progress``; False in a sweep's workers -- not part of the config, so a
    run's config hash is the same with and without bars).
    A scene design's ``name`` defaults to the run folder's name; it runs with ``threads`` torch threads.
    """
    config = parse_design_config(raw)
    out = Path(out)
    scene_design = not isinstance(config, OneDDesignConfig)
    if scene_design and config.name is None:   # the run's name is its folder's, not the staging folder's
        config = config.model_copy(update={"name": out.name})
    show = config.show_progress if show_progress is None else show_progress
    with staged_run(out, f"design/{config.design}", config.model_dump(mode="json"), overwrite=overwrite,
                    resume=resume, announce_kept=announce_kept) as staged:
        if staged.kept:
            return read_json(out / "metrics.json")
        if not scene_design:
            write_json(staged.path / "run_info.json", run_info(staged.run_id, config.plugins))
            return run_oned(config, staged.path, show)
        previous_threads = torch.get_num_threads()
        torch.set_num_threads(config.threads)
        try:
            info = dict(run_info(staged.run_id, config.plugins), torch_threads=torch.get_num_threads())
            write_json(staged.path / "run_info.json", info)
            return run_scene_design(config, staged.path, info, show)
        finally:
            torch.set_num_threads(previous_threads)
