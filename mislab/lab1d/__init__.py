"""The 1-D MIS lab (paper Sec. 4 and 7.4): integrands and techniques on an interval, every
combination strategy run on the same samples and compared with the exact theory.

Entry point: :func:`run_config` (``mislab run configs/1d/<name>.yaml --out DIR``).
Modules: :mod:`.config` (pydantic schema), :mod:`.problem` (integrand, techniques, sampling),
:mod:`.run` (the experiment, ``metrics.json`` and the data of its charts, drawn by :mod:`mislab.plots`).
"""

from mislab.lab1d.config import LabConfig, parse_config
from mislab.lab1d.run import run_config, run_experiment

__all__ = ["LabConfig", "parse_config", "run_config", "run_experiment"]
