"""Compiled (numba) implementations of the direction techniques, one sample at a time.

The torch code of :mod:`.bsdf`, :mod:`.light_points` and :mod:`.light_selection` is the REFERENCE
implementation of every technique (batched, differentiable, used by the contract tests and the
design module). This module is a second implementation of the same maths as scalar functions for
compiled loops: the render fast path (:mod:`mislab.scenes.kernel`) draws every technique's samples and
evaluates every technique's pdf at every sample in one pass over a pixel's samples, without [P, S, L]
temporaries. tests/test_render_kernels.py checks both implementations against each other (the same
uniforms give the same directions, and the pdfs agree to rounding at any direction).

Emitters are one table (:func:`emitter_table`): a kind per emitter and a row of float64 constants.
Kind :data:`EMITTER_QUAD` is the parallelogram of :class:`~mislab.techniques.geometry.QuadLights`;
another kind (triangles) adds its row layout, its branch in :func:`emitter_contains` and in each
sampler's set-up / sample functions, and nothing else changes.

Row layout of an emitter (float64 words)::

    0:3 corner   3:6 edge_u   6:9 edge_v   9:12 cross = edge_u x edge_v   12:15 grad_u   15:18 grad_v
    18 |cross|^2   19 |edge_u|   20 |edge_v|   21 area   22:25 unit normal   25 1 / |cross|
    26 the shortest edge (a triangle's edge band: every edge's tolerance uses it, as emitter_crossings)

Kind :data:`EMITTER_TRIANGLE` is a triangle of :class:`~mislab.techniques.geometry.TriangleLights`
(corner = vertex0, edges edge1, edge2: y = corner + u edge_u + v edge_v with u, v >= 0, u + v <= 1;
area |cross| / 2); only uniform-area sampling has a triangle branch (the spherical and parallel
samplers of triangle emitters keep their torch code).

Technique codes (:data:`TECHNIQUE_BSDF`, ...): a technique declares its code through
``kernel_form()`` (see :mod:`mislab.techniques.protocols`); the code of a light-mixture technique is
that of its point sampler. All arithmetic is float64; the caller rounds directions to the output
dtype before pdfs are evaluated (so a float32 sample is evaluated where it really points, as in the
torch path). Per (point, emitter) set-ups (the spherical rectangle's frame and angles, the clipped
Parallel polygon) are computed lazily into caches that the caller resets per point.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mislab import numba_cache
from mislab.techniques import geometry as _geometry_module
from mislab.techniques import kernel_forms as _kernel_forms_module
from mislab.techniques.geometry import EDGE_TOLERANCE, QuadLights, TriangleLights
from mislab.techniques.kernel_forms import (TECHNIQUE_BSDF, TECHNIQUE_PARALLEL, TECHNIQUE_SPHERICAL,
                                            TECHNIQUE_UNIFORM_AREA)

# the kernels below read constants of these modules (frozen into the compiled code): edits invalidate the cache
numba_cache.refresh_dependent_cache(__file__, [_geometry_module.__file__, _kernel_forms_module.__file__])

__all__ = ["EMITTER_QUAD", "EMITTER_TRIANGLE", "EMITTER_COLUMNS", "TECHNIQUE_BSDF", "TECHNIQUE_UNIFORM_AREA", "TECHNIQUE_SPHERICAL",
           "TECHNIQUE_PARALLEL", "CACHE_COLUMNS", "emitter_table", "band_epsilon"]

EMITTER_QUAD = 0
EMITTER_TRIANGLE = 1
EMITTER_COLUMNS = 36


CACHE_COLUMNS = 40
"""Width of a per (technique, emitter) set-up cache row (spherical: 19 words, parallel: 8 x 3 + 6 + 1)."""

_TWO_PI = 2.0 * math.pi
_INV_PI = 1.0 / math.pi
_TINY = 1e-12  # torch.nn.functional.normalize's eps


def emitter_table(lights) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(kinds [L] int64, rows [L, EMITTER_COLUMNS] float64, radiance [L, 3] float64) of the lights
    (QuadLights: EMITTER_QUAD rows; TriangleLights: EMITTER_TRIANGLE rows)."""
    triangles = isinstance(lights, TriangleLights)
    corner, edge_u, edge_v = (t.detach().to("cpu").double().numpy() for t in (lights.corner, lights.edge_u,
                                                                             lights.edge_v))
    cross = np.cross(edge_u, edge_v)
    cross_sq = (cross * cross).sum(-1)
    grad_u = np.cross(edge_v, cross) / cross_sq[:, None]
    grad_v = np.cross(cross, edge_u) / cross_sq[:, None]
    length = np.sqrt(cross_sq)
    length_u, length_v = np.linalg.norm(edge_u, axis=1), np.linalg.norm(edge_v, axis=1)
    shortest = np.minimum(np.minimum(length_u, length_v), np.linalg.norm(edge_v - edge_u, axis=1)) if triangles \
        else np.minimum(length_u, length_v)
    area = 0.5 * length if triangles else length
    # the rectangle's frame of spherical_setup (Urena et al. 2013), the same expressions, once per emitter
    axis_x = edge_u / length_u[:, None]
    axis_y = edge_v / length_v[:, None]
    axis_z = np.stack([axis_x[:, 1] * axis_y[:, 2] - axis_x[:, 2] * axis_y[:, 1],
                       axis_x[:, 2] * axis_y[:, 0] - axis_x[:, 0] * axis_y[:, 2],
                       axis_x[:, 0] * axis_y[:, 1] - axis_x[:, 1] * axis_y[:, 0]], axis=1)
    rows = np.concatenate([corner, edge_u, edge_v, cross, grad_u, grad_v, cross_sq[:, None],
                           length_u[:, None], length_v[:, None], area[:, None], cross / length[:, None],
                           (1.0 / length)[:, None], shortest[:, None], axis_x, axis_y, axis_z], axis=1)
    kinds = np.full(corner.shape[0], EMITTER_TRIANGLE if triangles else EMITTER_QUAD, dtype=np.int64)
    radiance = lights.radiance.detach().double().numpy().copy()
    return kinds, np.ascontiguousarray(rows), np.ascontiguousarray(radiance)


def band_epsilon(dtype_eps: float) -> float:
    """EDGE_TOLERANCE * eps of the output dtype: the edge band of the ray/emitter tests
    (:func:`mislab.techniques.geometry.parallelogram_tolerance`)."""
    return EDGE_TOLERANCE * dtype_eps


# ------------------------------------------------------------------------------------ small vector maths


@njit(cache=True, error_model="numpy", inline="always")
def _dot(ax, ay, az, bx, by, bz):
    return ax * bx + ay * by + az * bz


@njit(cache=True, error_model="numpy", inline="always")
def safe_normalize(x, y, z, fx, fy, fz):
    """x / |x|, or the fallback where |x| is 0 or not finite (geometry.safe_normalize)."""
    length = math.sqrt(x * x + y * y + z * z)
    if length > 2.2250738585072014e-308 and math.isfinite(length):
        return x / length, y / length, z / length
    return fx, fy, fz


@njit(cache=True, error_model="numpy", inline="always")
def _normalize(x, y, z):
    """torch.nn.functional.normalize: x / max(|x|, 1e-12)."""
    length = max(math.sqrt(x * x + y * y + z * z), _TINY)
    return x / length, y / length, z / length


# ------------------------------------------------------------------------------------ emitters


@njit(cache=True, error_model="numpy", inline="always")
def emitter_contains(kind, u, v, tol_u, tol_v):
    """The hit's surface coordinates (u, v) lie on the emitter, within the edge band: [0, 1]^2 for a quad."""
    if kind == EMITTER_QUAD:
        return (u >= -tol_u) and (u <= 1.0 + tol_u) and (v >= -tol_v) and (v <= 1.0 + tol_v)
    # EMITTER_TRIANGLE (geometry.emitter_crossings: one tolerance, that of the shortest edge)
    return (u >= -tol_u) and (v >= -tol_u) and (u + v <= 1.0 + tol_u)


# ------------------------------------------------------------------------------------ uniform area


@njit(cache=True, error_model="numpy")
def sample_uniform_area(kind, table, e, px, py, pz, nx, ny, nz, u0, u1):
    """Direction to y = corner + u0 edge_u + u1 edge_v (light_points._uniform_area_directions)."""
    return uniform_area_direction(kind, table[e, 0], table[e, 1], table[e, 2], table[e, 3], table[e, 4], table[e, 5],
                                  table[e, 6], table[e, 7], table[e, 8], px, py, pz, nx, ny, nz, u0, u1)


@njit(cache=True, error_model="numpy")
def uniform_area_direction(kind, c0, c1, c2, u0_, u1_, u2_, v0_, v1_, v2_, px, py, pz, nx, ny, nz, u0, u1):
    """:func:`sample_uniform_area` from the emitter's corner (c) and edges (u_, v_) as scalars (no array
    arguments: a call in a compiled loop then costs no reference counting). A triangle:
    y = corner + sqrt(u0) ((1 - u1) edge_u + u1 edge_v) (light_points._uniform_triangle_directions)."""
    if kind == EMITTER_TRIANGLE:
        root = math.sqrt(u0)
        tx = c0 + root * ((1.0 - u1) * u0_ + u1 * v0_) - px
        ty = c1 + root * ((1.0 - u1) * u1_ + u1 * v1_) - py
        tz = c2 + root * ((1.0 - u1) * u2_ + u1 * v2_) - pz
        return safe_normalize(tx, ty, tz, nx, ny, nz)
    tx = c0 + u0 * u0_ + u1 * v0_ - px
    ty = c1 + u0 * u1_ + u1 * v1_ - py
    tz = c2 + u0 * u2_ + u1 * v2_ - pz
    return safe_normalize(tx, ty, tz, nx, ny, nz)


# ------------------------------------------------------------------------------------ spherical


@njit(cache=True, error_model="numpy", inline="always")
def _unit(x, y, z):
    """x / max(|x|, 1e-12) as :func:`_normalize`, by one division and three products (within 1 ulp of it)."""
    inverse = 1.0 / max(math.sqrt(x * x + y * y + z * z), _TINY)
    return x * inverse, y * inverse, z * inverse


@njit(cache=True, error_model="numpy", inline="always")
def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@njit(cache=True, error_model="numpy", inline="always")
def _rectangle_setup(lu, lv, axx, axy, axz, ayx, ayy, ayz, azx, azy, azz, ox, oy, oz):
    """Urena et al. 2013 set-up of the rectangle with edge lengths lu, lv, unit frame axis_x, axis_y, axis_z
    and corner - x = (ox, oy, oz), without branches (selects): the 19 words of :func:`spherical_setup`."""
    x0 = _dot(ox, oy, oz, axx, axy, axz)
    y0 = _dot(ox, oy, oz, ayx, ayy, ayz)
    z0 = _dot(ox, oy, oz, azx, azy, azz)
    front = z0 < 0.0
    flip = z0 > 0.0
    azx, azy, azz = (-azx if flip else azx), (-azy if flip else azy), (-azz if flip else azz)
    z0 = -z0 if flip else z0
    x1 = x0 + lu
    y1 = y0 + lv
    cx, cy, cz = _cross(x0, y0, z0, x1, y0, z0)
    n0x, n0y, n0z = _unit(cx, cy, cz)
    cx, cy, cz = _cross(x1, y0, z0, x1, y1, z0)
    n1x, n1y, n1z = _unit(cx, cy, cz)
    cx, cy, cz = _cross(x1, y1, z0, x0, y1, z0)
    n2x, n2y, n2z = _unit(cx, cy, cz)
    cx, cy, cz = _cross(x0, y1, z0, x0, y0, z0)
    n3x, n3y, n3z = _unit(cx, cy, cz)
    g0 = _angle_between_unit(-n0x, -n0y, -n0z, n1x, n1y, n1z)
    g1 = _angle_between_unit(-n1x, -n1y, -n1z, n2x, n2y, n2z)
    g2 = _angle_between_unit(-n2x, -n2y, -n2z, n3x, n3y, n3z)
    g3 = _angle_between_unit(-n3x, -n3y, -n3z, n0x, n0y, n0z)
    solid_angle = max(g0 + g1 + g2 + g3 - _TWO_PI, 0.0)
    solid_angle = solid_angle if (front and z0 < 0.0) else 0.0
    return (x0, x1, y0, y1, z0, n0z, n2z, g0 + g1 - _TWO_PI, g2 + g3, solid_angle,
            axx, axy, axz, ayx, ayy, ayz, azx, azy, azz)


@njit(cache=True, error_model="numpy")
def spherical_setup(kind, table, e, px, py, pz, out, t, light):
    """Urena et al. 2013 set-up of one (point, rectangle) pair (light_points._spherical_rectangle_setup)
    into out[t, light, 0:19]: x0 x1 y0 y1 z0 b0 b1 angle_low angle_high solid_angle, axis_x, axis_y, axis_z
    (the frame: edge_u / |edge_u|, edge_v / |edge_v| and their cross product, per emitter in emitter_table)."""
    values = _rectangle_setup(table[e, 19], table[e, 20], table[e, 27], table[e, 28], table[e, 29], table[e, 30],
                              table[e, 31], table[e, 32], table[e, 33], table[e, 34], table[e, 35],
                              table[e, 0] - px, table[e, 1] - py, table[e, 2] - pz)
    for word in range(SPHERICAL_WORDS):
        out[t, light, word] = values[word]


SETUP_LANES = 16
"""Most rectangles whose spherical set-ups the render kernel computes all at once per point
(:func:`spherical_setup_lanes`, in arrays of this many lanes); with more emitters it sets them up one by one,
when a sample first needs one."""

SETUP_INPUTS = 14
"""Words per rectangle of :func:`spherical_setup_lanes`' inputs (:func:`spherical_setup_inputs`)."""

SPHERICAL_WORDS = 19
"""Words of a spherical set-up (:func:`spherical_setup`'s out[t, light, 0:19], the rows of
:func:`spherical_setup_lanes`' terms)."""


@njit(cache=True, error_model="numpy", inline="always")
def spherical_setup_inputs(table, lights, inputs):
    """Fill inputs [SETUP_INPUTS, SETUP_LANES] with the rectangles 0..lights-1 of the emitter table (lu, lv, the
    frame's 9 words, the corner), the lanes after the last repeating it; returns the lanes to compute: lights
    rounded up to 4 (the vector width the loop gets)."""
    lanes = min(((lights + 3) // 4) * 4, SETUP_LANES)
    for j in range(lanes):
        e = min(j, lights - 1)
        inputs[0, j], inputs[1, j] = table[e, 19], table[e, 20]
        for word in range(9):
            inputs[2 + word, j] = table[e, 27 + word]
        inputs[11, j], inputs[12, j], inputs[13, j] = table[e, 0], table[e, 1], table[e, 2]
    return lanes


@njit(cache=True, error_model="numpy", inline="always")
def spherical_setup_lanes(lanes, inputs, px, py, pz, terms):
    """:func:`spherical_setup` of every rectangle of ``inputs`` (:func:`spherical_setup_inputs`) at x at once:
    terms[word, j] for lanes j < ``lanes`` -- the same numbers. Inlined into a caller that allocates ``inputs``
    and ``terms`` with constant shapes ([SETUP_INPUTS, SETUP_LANES], [SPHERICAL_WORDS, SETUP_LANES]), the loop is
    vectorized (4 lanes: staircase-2's 6 rectangles in ~150 ns per point against ~360 ns one by one)."""
    for j in range(lanes):
        values = _rectangle_setup(inputs[0, j], inputs[1, j], inputs[2, j], inputs[3, j], inputs[4, j],
                                  inputs[5, j], inputs[6, j], inputs[7, j], inputs[8, j], inputs[9, j],
                                  inputs[10, j], inputs[11, j] - px, inputs[12, j] - py, inputs[13, j] - pz)
        terms[0, j], terms[1, j], terms[2, j], terms[3, j], terms[4, j] = values[0], values[1], values[2], \
            values[3], values[4]
        terms[5, j], terms[6, j], terms[7, j], terms[8, j], terms[9, j] = values[5], values[6], values[7], \
            values[8], values[9]
        terms[10, j], terms[11, j], terms[12, j] = values[10], values[11], values[12]
        terms[13, j], terms[14, j], terms[15, j] = values[13], values[14], values[15]
        terms[16, j], terms[17, j], terms[18, j] = values[16], values[17], values[18]


# fdlibm's asin (e_asin.c): pio2 split and the rational approximation R(t) = t P(t) / Q(t) of
# (asin(x) - x) / x at t = x^2 (|x| < 0.5) and t = (1 - |x|) / 2 (0.5 <= |x| <= 1)
_ASIN_PIO2_HIGH = 1.57079632679489655800e+00
_ASIN_PIO2_LOW = 6.12323399573676603587e-17
_ASIN_P = (1.66666666666666657415e-01, -3.25565818622400915405e-01, 2.01212532134862925881e-01,
           -4.00555345006794114027e-02, 7.91534994289814532176e-04, 3.47933107596021167570e-05)
_ASIN_Q = (-2.40339491173441421878e+00, 2.02094576023350569471e+00, -6.88283971605453293030e-01,
           7.70381505559019352791e-02)


@njit(cache=True, error_model="numpy", inline="always")
def asin_unit(x):
    """asin x for x in [0, 1] to ~1-2 ulp, without a library call and without branches (a loop of them
    vectorizes; libm's does not): fdlibm's R(t) at t = x^2 below 0.5, else pi/2 - 2 (s + s R(t)) with
    s = sqrt(t), t = (1 - x) / 2 (fdlibm's form for x >= 0.975, here from 0.5 on: at most 1 ulp more)."""
    small = x < 0.5
    t = x * x if small else (1.0 - x) * 0.5
    p0, p1, p2, p3, p4, p5 = _ASIN_P
    q1, q2, q3, q4 = _ASIN_Q
    ratio = t * (p0 + t * (p1 + t * (p2 + t * (p3 + t * (p4 + t * p5))))) / (1.0 + t * (q1 + t * (q2 + t * (q3 + t * q4))))
    s = x if small else math.sqrt(t)
    return s + s * ratio if small else _ASIN_PIO2_HIGH - (2.0 * (s + s * ratio) - _ASIN_PIO2_LOW)


@njit(cache=True, error_model="numpy", inline="always")
def _angle_between_unit(ax, ay, az, bx, by, bz):
    """light_points._angle_between (pbrt-v4 AngleBetween) of unit vectors, with selects for its branch and
    :func:`asin_unit` for libm's asin: inlined, no call (spherical_setup: 120 -> ~70 ns per rectangle with the
    per-emitter frame, measured on staircase-2's points)."""
    opposite = _dot(ax, ay, az, bx, by, bz) < 0.0
    dx = ax + bx if opposite else bx - ax
    dy = ay + by if opposite else by - ay
    dz = az + bz if opposite else bz - az
    half = asin_unit(min(math.sqrt(dx * dx + dy * dy + dz * dz) / 2.0, 1.0))
    return math.pi - 2.0 * half if opposite else 2.0 * half


# Cody-Waite split of pi / 2 (fdlibm's pio2_1, pio2_1t: q * _PIO2_HIGH is exact for |q| < 2^20) and the
# minimax polynomials of sin and cos on [-pi/4, pi/4] (Cephes sin.c, sincof / coscof; ~1 ulp)
_PIO2_HIGH = 1.57079632673412561417e+00
_PIO2_LOW = 6.07710050650619224932e-11
_TWO_OVER_PI = 0.63661977236758134308
_SIN_COEFFICIENTS = (1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6,
                     -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1)
_COS_COEFFICIENTS = (-1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7,
                     2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2)


@njit(cache=True, error_model="numpy", inline="always")
def sincos(x):
    """(sin x, cos x) to ~1 ulp for |x| < 2^20, without a library call and without branches, so a loop of
    them vectorizes (libm's sincos does not): x = q pi/2 + r with |r| <= pi/4 (Cody-Waite), the Cephes
    polynomials at r, then the quadrant q mod 4 by selects."""
    q = math.floor(x * _TWO_OVER_PI + 0.5)
    r = (x - q * _PIO2_HIGH) - q * _PIO2_LOW
    r2 = r * r
    s0, s1, s2, s3, s4, s5 = _SIN_COEFFICIENTS
    c0, c1, c2, c3, c4, c5 = _COS_COEFFICIENTS
    sine = r + r * r2 * (((((s0 * r2 + s1) * r2 + s2) * r2 + s3) * r2 + s4) * r2 + s5)
    cosine = 1.0 - 0.5 * r2 + r2 * r2 * (((((c0 * r2 + c1) * r2 + c2) * r2 + c3) * r2 + c4) * r2 + c5)
    quadrant = np.int64(q) & 3
    odd = (quadrant & 1) != 0
    sin_out = cosine if odd else sine
    cos_out = sine if odd else cosine
    sin_out = -sin_out if quadrant >= 2 else sin_out
    cos_out = -cos_out if (quadrant == 1 or quadrant == 2) else cos_out
    return sin_out, cos_out


@njit(cache=True, error_model="numpy")
def spherical_directions_batch(count, terms, u0, u1, nx, ny, nz, out_x, out_y, out_z):
    """SphericalSampler.sample's Urena et al. 2013 Algorithm 1 for ``count`` samples of one point at once,
    structure of arrays (a loop without branches or library calls, so it vectorizes): terms [18, >= count]
    per sample = set-up words 0:9 (x0 x1 y0 y1 z0 b0 b1 angle_low angle_high) then 10:19 (the frame axes
    x, y, z), u0 u1 [>= count]; writes the unit direction to y = x + xu axis_x + yv axis_y + z0 axis_z,
    or the normal n where that is not finite (safe_normalize; the caller falls back to uniform area
    sampling wherever a component is not finite)."""
    for i in range(count):
        x0, x1, y0, y1, z0 = terms[0, i], terms[1, i], terms[2, i], terms[3, i], terms[4, i]
        b0, b1 = terms[5, i], terms[6, i]
        uu = u0[i]
        au = uu * terms[7, i] + (uu - 1.0) * terms[8, i]
        sin_au, cos_au = sincos(au)
        fu = (cos_au * b0 - b1) / sin_au
        cu = math.copysign(1.0 / math.sqrt(fu * fu + b0 * b0), fu)
        cu = min(max(cu, -1.0 + 1e-15), 1.0 - 1e-15)
        xu = -(cu * z0) / math.sqrt(max(1.0 - cu * cu, 1e-300))
        xu = min(max(xu, x0), x1)
        dd_sq = xu * xu + z0 * z0
        dd = math.sqrt(dd_sq)
        h0 = y0 / math.sqrt(dd_sq + y0 * y0)
        h1 = y1 / math.sqrt(dd_sq + y1 * y1)
        hv = h0 + u1[i] * (h1 - h0)
        hv2 = hv * hv
        yv = hv * dd / math.sqrt(max(1.0 - hv2, 1e-300))
        yv = yv if hv2 < 1.0 - 1e-14 else y1
        yv = min(max(yv, y0), y1)
        ox = xu * terms[9, i] + yv * terms[12, i] + z0 * terms[15, i]
        oy = xu * terms[10, i] + yv * terms[13, i] + z0 * terms[16, i]
        oz = xu * terms[11, i] + yv * terms[14, i] + z0 * terms[17, i]
        length = math.sqrt(ox * ox + oy * oy + oz * oz)
        usable = (length > 2.2250738585072014e-308) & (length < math.inf)  # safe_normalize's test
        out_x[i] = ox / length if usable else nx
        out_y[i] = oy / length if usable else ny
        out_z[i] = oz / length if usable else nz


# ------------------------------------------------------------------------------------ parallel


@njit(cache=True, error_model="numpy")
def parallel_setup(kind, table, e, px, py, pz, mx, my, mz, clip_epsilon, out, t, light):
    """Clipped central projection of the emitter onto {(z - x) . m = 1} (light_points.projected_light_polygon)
    into out: vertices relative to x (8 x 3, words 0:24), fan-triangle areas (6, words 24:30), their sum (30)."""
    nx, ny, nz = _normalize(mx, my, mz)
    relative = np.empty((4, 3))
    relative[0, 0], relative[0, 1], relative[0, 2] = table[e, 0] - px, table[e, 1] - py, table[e, 2] - pz
    for c in range(3):
        relative[1, c] = relative[0, c] + table[e, 3 + c]
        relative[2, c] = relative[1, c] + table[e, 6 + c]
        relative[3, c] = relative[0, c] + table[e, 6 + c]
    height = np.empty(4)
    for i in range(4):
        height[i] = relative[i, 0] * nx + relative[i, 1] * ny + relative[i, 2] * nz - clip_epsilon
    slots = np.empty((8, 3))
    count = 0
    for i in range(4):
        j = (i + 1) % 4
        inside = height[i] >= 0.0
        if inside:
            for c in range(3):
                slots[count, c] = relative[i, c]
            count += 1
        if inside != (height[j] >= 0.0):
            fraction = height[i] / (height[i] - height[j])
            for c in range(3):
                slots[count, c] = relative[i, c] + fraction * (relative[j, c] - relative[i, c])
            count += 1
    total = 0.0
    if count < 3:
        for k in range(8):
            out[t, light, 3 * k], out[t, light, 3 * k + 1], out[t, light, 3 * k + 2] = nx, ny, nz
        for k in range(6):
            out[t, light, 24 + k] = 0.0
        out[t, light, 30] = 0.0
        return
    for k in range(count, 8):
        for c in range(3):
            slots[k, c] = slots[0, c]
    for k in range(8):
        depth = slots[k, 0] * nx + slots[k, 1] * ny + slots[k, 2] * nz
        if not depth > 0.0:
            depth = 1.0
        for c in range(3):
            out[t, light, 3 * k + c] = slots[k, c] / depth
    for k in range(6):
        e1x, e1y, e1z = out[t, light, 3 * (k + 1)] - out[t, light, 0], out[t, light, 3 * (k + 1) + 1] - out[t, light, 1], out[t, light, 3 * (k + 1) + 2] - out[t, light, 2]
        e2x, e2y, e2z = out[t, light, 3 * (k + 2)] - out[t, light, 0], out[t, light, 3 * (k + 2) + 1] - out[t, light, 1], out[t, light, 3 * (k + 2) + 2] - out[t, light, 2]
        cx, cy, cz = _cross(e1x, e1y, e1z, e2x, e2y, e2z)
        area = 0.5 * abs(cx * nx + cy * ny + cz * nz)
        out[t, light, 24 + k] = area
        total += area
    out[t, light, 30] = total


@njit(cache=True, error_model="numpy")
def sample_parallel(setup, t, light, mx, my, mz, u0, u1):
    """A direction uniform on the projected polygon (light_points.sample_projected_polygon); the plane
    normal where the polygon is empty."""
    nx, ny, nz = _normalize(mx, my, mz)
    total = 0.0
    for k in range(6):
        total += setup[t, light, 24 + k]
    if not total > 0.0:
        return nx, ny, nz
    target = u0 * total
    last_positive = 0
    for k in range(6):
        if setup[t, light, 24 + k] > 0.0:
            last_positive = k
    cumulative = 0.0
    triangle = 6
    for k in range(6):
        cumulative += setup[t, light, 24 + k]
        if cumulative > target:
            triangle = k
            break
    triangle = min(triangle, last_positive)
    before = 0.0
    for k in range(triangle):
        before += setup[t, light, 24 + k]
    chosen = setup[t, light, 24 + triangle]
    safe = chosen if chosen > 0.0 else 1.0
    rescaled = min(max((target - before) / safe, 0.0), 1.0)
    root = math.sqrt(rescaled)
    a = 3 * (triangle + 1)
    b = 3 * (triangle + 2)
    zx = setup[t, light, 0] + root * ((1.0 - u1) * (setup[t, light, a] - setup[t, light, 0]) + u1 * (setup[t, light, b] - setup[t, light, 0]))
    zy = setup[t, light, 1] + root * ((1.0 - u1) * (setup[t, light, a + 1] - setup[t, light, 1]) + u1 * (setup[t, light, b + 1] - setup[t, light, 1]))
    zz = setup[t, light, 2] + root * ((1.0 - u1) * (setup[t, light, a + 2] - setup[t, light, 2]) + u1 * (setup[t, light, b + 2] - setup[t, light, 2]))
    return safe_normalize(zx, zy, zz, nx, ny, nz)


@njit(cache=True, error_model="numpy")
def parallel_pdf(area, clip_epsilon, distance, cosine):
    """1 / (A_proj (m . w)^3) at a front hit with (y - x) . m >= clip_epsilon (ParallelSampler); ``area``:
    A_proj, word 30 of the set-up."""
    if distance * cosine >= clip_epsilon and area > 0.0 and cosine > 0.0:
        return 1.0 / (area * cosine * cosine * cosine)
    return 0.0


# ------------------------------------------------------------------------------------ light choice


# ------------------------------------------------------------------------------------ BSDF


@njit(cache=True, error_model="numpy")
def bsdf_lobe_axis(nx, ny, nz, ox, oy, oz, exponent):
    """Sampling lobe (bsdf._lobe): (axis, exponent k) -- the mirror direction and e for Phong, n and 1
    for Lambertian; also returns the mirror direction (the Phong BRDF's axis)."""
    d = 2.0 * _dot(ox, oy, oz, nx, ny, nz)
    rx, ry, rz = safe_normalize(d * nx - ox, d * ny - oy, d * nz - oz, nx, ny, nz)
    if exponent > 0.0:
        return rx, ry, rz, exponent, rx, ry, rz
    return nx, ny, nz, 1.0, rx, ry, rz


@njit(cache=True, error_model="numpy")
def sample_lobe(ax, ay, az, k, u0, u1):
    """Power-cosine lobe sample (bsdf.sample_bsdf): cos = (1 - u0)^(1/(k+1)), azimuth 2 pi u1, in the
    Duff et al. 2017 frame of the axis. The azimuth's sine and cosine by :func:`sincos` (within 2 ulp of
    libm's, inlined: libm's sincos was ~8% of the veach-mis render, perf)."""
    cos_alpha = math.sqrt(1.0 - u0) if k == 1.0 else (1.0 - u0) ** (1.0 / (k + 1.0))
    sin_alpha = math.sqrt(max(1.0 - cos_alpha * cos_alpha, 0.0))
    phi = _TWO_PI * u1
    sign = 1.0 if az >= 0.0 else -1.0
    a = -1.0 / (sign + az)
    b = ax * ay * a
    tx, ty, tz = 1.0 + sign * ax * ax * a, sign * b, -sign * ax
    bx, by, bz = b, sign + ay * ay * a, -ay
    sine, cosine = sincos(phi)
    cp = sin_alpha * cosine
    sp = sin_alpha * sine
    dx = cp * tx + sp * bx + cos_alpha * ax
    dy = cp * ty + sp * by + cos_alpha * ay
    dz = cp * tz + sp * bz + cos_alpha * az
    return safe_normalize(dx, dy, dz, ax, ay, az)


@njit(cache=True, error_model="numpy")
def lobe_pdf(ax, ay, az, k, wx, wy, wz):
    """(k + 1) / (2 pi) max(0, a . w)^k (bsdf.bsdf_pdf)."""
    cosine = max(_dot(ax, ay, az, wx, wy, wz), 0.0)
    if k == 1.0:
        return cosine * _INV_PI
    return (k + 1.0) / _TWO_PI * cosine ** k


@njit(cache=True, error_model="numpy")
def brdf_scalar(exponent, rx, ry, rz, cosine, wx, wy, wz):
    """The scalar BRDF factor (bsdf.brdf_lobe): 1/pi or (e+2)/(2 pi) max(0, r . w)^e where n . w > 0."""
    if not cosine > 0.0:
        return 0.0
    if exponent > 0.0:
        return (exponent + 2.0) / _TWO_PI * max(_dot(rx, ry, rz, wx, wy, wz), 0.0) ** exponent
    return _INV_PI

