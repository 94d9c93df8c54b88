"""Rendering experiments: YAML-configured comparisons of MIS weightings on a scene (paper Table 1).

``run_config(raw, out)`` validates the config (:mod:`mislab.experiments.schema`), renders every
method on the same pixels (:mod:`mislab.experiments.runner`), and writes metrics.json
(schema: ``docs/metrics-schema.md``), images, weight maps and charts into ``out``.
"""

from mislab.experiments.runner import parse_config, run_config

__all__ = ["run_config", "parse_config"]
