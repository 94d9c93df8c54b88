"""``mislab design CONFIG``: validate a design config, train, save, evaluate (paper Sec. 8.3 generalized).

The top-level key ``design`` selects the problem:
- ``oned``: a learned 1-D mixture added to fixed 1-D techniques, evaluated by exact quadrature
  (:mod:`mislab.design.run_oned`);
- ``light_selection``: a learned per-cell reweighting of Trained light selection next to Trained
  (NoMax rediscovered; :mod:`mislab.design.run_scene`);
- ``plane_orientation``: a plane-projection light sampler with a learned plane orientation next
  to Spherical (Parallel rediscovered; :mod:`mislab.design.run_scene`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from mislab.config import ConfigError, validation_error

KINDS = ("oned", "light_selection", "plane_orientation")


def run_config(raw: dict[str, Any], out: Path, overwrite: bool = False, resume: bool = False) -> dict:
    """Validate ``raw`` (a parsed YAML mapping), run the design, write outputs into ``out``; returns metrics.

    The folder is all or nothing (:func:`mislab.runs.staged_run`, run kind ``design/<design>``,
    ``run_info.json`` first (:func:`mislab.runs.run_info`: versions, commit, plugins), completion
    marker ``run.complete.json`` written last); a non-empty ``out`` raises
    :class:`mislab.runs.RunFolderError` unless ``overwrite`` or ``resume`` (a complete run of the
    same config is kept and its metrics returned). Config errors are raised before ``out`` is touched.
    """
    if not isinstance(raw, dict):
        raise ConfigError("config: the top level must be a mapping")
    kind = raw.get("design")
    if kind is None and ("problem" in raw or "scene" in raw):
        raise ConfigError("config: key 'design': missing; this is an experiment config, run it with `mislab run`")
    if kind not in KINDS:
        raise ConfigError(f"config: key 'design': expected one of {list(KINDS)}, got {kind!r}")
    out = Path(out)
    if kind == "oned":
        from mislab.design.run_oned import OneDDesignConfig, run_oned as run

        model = OneDDesignConfig
    else:
        from mislab.design.run_scene import LightSelectionDesignConfig, PlaneDesignConfig, run_scene_design as run

        model = LightSelectionDesignConfig if kind == "light_selection" else PlaneDesignConfig
    try:
        config = model.model_validate(raw)
    except ValidationError as error:
        raise validation_error(error) from error
    if kind != "oned":
        from mislab.design import run_scene

        config.scene_model()                    # the scene block (keys, camera frame): ConfigError naming the key
        run_scene.design_ray_workers(config)    # an invalid $MISLAB_RAY_WORKERS: ConfigError naming it
    from mislab.imageio import atomic_write
    from mislab.runs import run_info, staged_run

    with staged_run(out, f"design/{kind}", config.model_dump(mode="json"), overwrite=overwrite,
                    resume=resume) as staged:
        if staged.kept:
            return json.loads((out / "metrics.json").read_text())
        text = json.dumps(run_info(staged.run_id, config.plugins), indent=2) + "\n"
        atomic_write(staged.path / "run_info.json", lambda temporary: temporary.write_text(text))
        return run(config, staged.path)
