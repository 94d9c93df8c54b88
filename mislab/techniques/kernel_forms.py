"""What a technique declares to take the compiled render path (no numba here: cheap to import).

:class:`KernelForm` names the compiled implementation (:mod:`mislab.techniques.kernels`) of a technique
or point sampler; the codes below are its ``code``. See :mod:`mislab.techniques.protocols`.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["KernelForm", "TECHNIQUE_BSDF", "TECHNIQUE_UNIFORM_AREA", "TECHNIQUE_SPHERICAL", "TECHNIQUE_PARALLEL"]

TECHNIQUE_BSDF = 0
TECHNIQUE_UNIFORM_AREA = 1
TECHNIQUE_SPHERICAL = 2
TECHNIQUE_PARALLEL = 3


@dataclass(frozen=True)
class KernelForm:
    """Which compiled technique implements a technique or point sampler exactly.

    code: ``TECHNIQUE_BSDF``, ``TECHNIQUE_UNIFORM_AREA``, ``TECHNIQUE_SPHERICAL`` or ``TECHNIQUE_PARALLEL``;
    parameter: the sampler's option (Spherical: min_solid_angle [sr]; Parallel: clip_epsilon), else 0.
    """

    code: int
    parameter: float = 0.0
