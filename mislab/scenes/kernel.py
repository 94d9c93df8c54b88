"""The compiled render path: one pass over the samples of a pixel block (numba, GIL released).

For every shading point of a block and every one of its K * M samples, :func:`render_block`

1. maps the technique's uniforms to a direction (:mod:`mislab.techniques.kernels`: the light choice by
   inverse CDF of the technique's light weights, then its point sampler; or the BSDF lobe);
2. rounds the direction to the output dtype and evaluates EVERY technique's pdf there: the BSDF lobe
   pdf, and for light-mixture techniques sum_l w_l(x) p_l(w) over the emitters whose front the ray
   crosses (the light hit list of the direction, found by the ray/emitter tests of every emitter: no
   [P, S, L] temporaries; per (point, emitter) set-ups are computed once per point and only for the
   emitters a sample needs);
3. traces the closest-hit ray with embree (``rtcIntersect8``, packets of the rays of one pixel) for the
   directions that are above the surface AND cross an emitter's front -- any other direction has
   f = 0 whatever it hits, so it is not traced (the ray/emitter test is the one the pdfs use, which
   accepts an edge band around each emitter: a superset of embree's hits);
4. f(w) = Le(closest hit, if it is an emitter seen from its front) * brdf(w) * (n . w)
   (:mod:`mislab.scenes.integrand`).

The result is the torch path's (f, pdf) for the same uniforms, to rounding: the random numbers are
drawn by the techniques' ``kernel_uniforms`` from the block's generator exactly as their ``sample``
draws them, so the same seed gives the same samples on either path. Arithmetic is float64; directions
are rounded to the output dtype (float32 or float64) before pdfs, f and the ray (float32, as embree)
are evaluated. Memory: the outputs, the uniforms, and per call O(N L) set-up caches and O(K M)
per-pixel scratch -- independent of the number of pixels in the block beyond its outputs.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mislab.scenes.embree import PACKET, rtc_intersect8
from mislab.techniques.kernels import (
    CACHE_COLUMNS,
    TECHNIQUE_BSDF,
    TECHNIQUE_PARALLEL,
    TECHNIQUE_SPHERICAL,
    TECHNIQUE_UNIFORM_AREA,
    bsdf_lobe_axis,
    brdf_scalar,
    choose_light,
    emitter_hit,
    lobe_pdf,
    parallel_pdf,
    parallel_setup,
    sample_lobe,
    sample_parallel,
    sample_spherical,
    sample_uniform_area,
    spherical_pdf,
    spherical_setup,
    uniform_area_pdf,
)

__all__ = ["render_block"]

_INVALID = 0xFFFFFFFF
# float32-word offsets in RTCRayHit8 (mislab.scenes.embree.ray_packet_layout)
_ORG, _TNEAR, _DIR, _TIME, _TFAR, _MASK, _ID, _FLAGS, _PRIM, _GEOM = 0, 24, 32, 56, 64, 72, 80, 88, 136, 144
_PACKET_WORDS = 20 * PACKET


@njit(cache=True, error_model="numpy")
def _ensure_setup(code, kind, emitter, caches, stamps, t, light, stamp, px, py, pz, mx, my, mz, parameter):
    """Fill caches[t, light] with the (point, emitter) set-up of technique t's point sampler unless
    it was computed for this point (``stamp``) already."""
    if stamps[t, light] != stamp:
        if code == TECHNIQUE_SPHERICAL:
            spherical_setup(kind, emitter, light, px, py, pz, caches, t, light)
        elif code == TECHNIQUE_PARALLEL:
            parallel_setup(kind, emitter, light, px, py, pz, mx, my, mz, parameter, caches, t, light)
        stamps[t, light] = stamp


@njit(cache=True, nogil=True, error_model="numpy")
def render_block(position, normal, wo, albedo, exponent, uniforms, sample_technique, technique_code,
                 technique_parameter, weights, plane_normal, emitter_kind, emitter, radiance, emitter_normal32,
                 scene_handle, triangle_light, band, round32, restrict_light, trace, f_out, pdf_out,
                 directions_out):
    """Samples, pdfs and f of one pixel block (see the module docstring).

    position, normal, wo, albedo [P, 3], exponent [P]: the shading points (float64).
    uniforms [P, S, 3] float64: per sample the technique's uniforms (S = K * M, sample s belongs to
        technique ``sample_technique[s % M]``; word 0 is the light-choice uniform of light techniques).
    technique_code [N] (mislab.techniques.kernels.TECHNIQUE_*), technique_parameter [N] (spherical:
        min_solid_angle, parallel: clip_epsilon), weights [N, P, L] float64 (light techniques'
        light_weights), plane_normal [N, P, 3] (parallel techniques' projection-plane normals).
    emitter_kind [L], emitter [L, EMITTER_COLUMNS], radiance [L, 3] float64, emitter_normal32 [L, 3]
        float32 (the facing test of the closest hit, in float32 as Scene.first_hit_light).
    scene_handle: the embree scene (EmbreeTriangles.handle); triangle_light [T + 1]: the emitter of a
        triangle (-1: a surface; entry T = -1 for a miss).
    band: the edge band (kernels.band_epsilon of the output dtype); round32: output dtype is float32;
    restrict_light: -1, or the emitter whose contribution alone f keeps (per-light problems);
    trace: False skips the rays and f (f_out is left untouched; for pdf tests).
    f_out [P, S, 3], pdf_out [P, S, N] (float32 or float64), directions_out [P, S, 3] or [0, 0, 3].
    """
    points = position.shape[0]
    samples = uniforms.shape[1]
    per_iteration = sample_technique.shape[0]
    techniques = technique_code.shape[0]
    lights = emitter.shape[0]
    keep_directions = directions_out.shape[0] > 0
    caches = np.zeros((techniques, lights, CACHE_COLUMNS))
    stamps = np.zeros((techniques, lights), dtype=np.int64)
    cdf = np.zeros((techniques, lights))
    total = np.zeros(techniques)
    last_positive = np.zeros(techniques, dtype=np.int64)
    directions = np.empty((samples, 3))
    cosines = np.empty(samples)
    queue = np.empty(samples, dtype=np.int64)
    pdf = np.empty(techniques)
    # one 64-byte aligned RTCRayHit8 and valid mask
    packet_storage = np.zeros(_PACKET_WORDS + 16, dtype=np.float32)
    offset = (16 - (packet_storage.ctypes.data // 4) % 16) % 16
    packet = packet_storage[offset:offset + _PACKET_WORDS]
    packet_bits = packet.view(np.uint32)
    valid_storage = np.zeros(PACKET + 16, dtype=np.int32)
    valid_offset = (16 - (valid_storage.ctypes.data // 4) % 16) % 16
    valid = valid_storage[valid_offset:valid_offset + PACKET]
    valid_address = valid.ctypes.data
    packet_address = packet.ctypes.data
    for p in range(points):
        stamp = p + 1
        px, py, pz = position[p, 0], position[p, 1], position[p, 2]
        nx, ny, nz = normal[p, 0], normal[p, 1], normal[p, 2]
        e = exponent[p]
        ax, ay, az, k, rx, ry, rz = bsdf_lobe_axis(nx, ny, nz, wo[p, 0], wo[p, 1], wo[p, 2], e)
        for t in range(techniques):
            if technique_code[t] == TECHNIQUE_BSDF:
                continue
            running = 0.0
            last = 0
            for light in range(lights):
                value = weights[t, p, light]
                running += value
                cdf[t, light] = running
                if value > 0.0:
                    last = light
            total[t] = running
            last_positive[t] = last
        queued = 0
        for s in range(samples):
            t = sample_technique[s % per_iteration]
            code = technique_code[t]
            mx, my, mz = plane_normal[t, p, 0], plane_normal[t, p, 1], plane_normal[t, p, 2]
            u0, u1, u2 = uniforms[p, s, 0], uniforms[p, s, 1], uniforms[p, s, 2]
            # 1. the sample's direction
            if code == TECHNIQUE_BSDF:
                wx, wy, wz = sample_lobe(ax, ay, az, k, u1, u2)
            elif not total[t] > 0.0:
                wx, wy, wz = nx, ny, nz  # the technique cannot sample here: the normal, pdf 0
            else:
                light = choose_light(cdf, t, last_positive[t], u0)
                kind = emitter_kind[light]
                if code == TECHNIQUE_UNIFORM_AREA:
                    wx, wy, wz = sample_uniform_area(kind, emitter, light, px, py, pz, nx, ny, nz, u1, u2)
                elif code == TECHNIQUE_SPHERICAL:
                    _ensure_setup(code, kind, emitter, caches, stamps, t, light, stamp, px, py, pz, mx, my, mz,
                                  technique_parameter[t])
                    wx, wy, wz = sample_spherical(kind, emitter, light, caches, t, light, technique_parameter[t],
                                                  px, py, pz, nx, ny, nz, u1, u2)
                else:
                    _ensure_setup(code, kind, emitter, caches, stamps, t, light, stamp, px, py, pz, mx, my, mz,
                                  technique_parameter[t])
                    wx, wy, wz = sample_parallel(caches, t, light, mx, my, mz, u1, u2)
            if round32:
                wx, wy, wz = float(np.float32(wx)), float(np.float32(wy)), float(np.float32(wz))
            directions[s, 0], directions[s, 1], directions[s, 2] = wx, wy, wz
            if keep_directions:
                directions_out[p, s, 0], directions_out[p, s, 1], directions_out[p, s, 2] = wx, wy, wz
            # 2. every technique's pdf at w
            for t in range(techniques):
                if technique_code[t] == TECHNIQUE_BSDF:
                    pdf[t] = lobe_pdf(ax, ay, az, k, wx, wy, wz)
                else:
                    pdf[t] = 0.0
            crossed = False
            for light in range(lights):
                kind = emitter_kind[light]
                hit, distance, cos_light = emitter_hit(kind, emitter, light, px, py, pz, wx, wy, wz, band)
                if not hit:
                    continue
                crossed = True
                for t in range(techniques):
                    code = technique_code[t]
                    if code == TECHNIQUE_BSDF:
                        continue
                    weight = weights[t, p, light]
                    if weight == 0.0:
                        continue
                    if code == TECHNIQUE_UNIFORM_AREA:
                        density = uniform_area_pdf(emitter, light, distance, cos_light)
                    elif code == TECHNIQUE_SPHERICAL:
                        _ensure_setup(code, kind, emitter, caches, stamps, t, light, stamp, px, py, pz, 0.0, 0.0, 0.0,
                                      technique_parameter[t])
                        density = spherical_pdf(emitter, light, caches, t, light, technique_parameter[t], distance,
                                                cos_light)
                    else:
                        mx, my, mz = plane_normal[t, p, 0], plane_normal[t, p, 1], plane_normal[t, p, 2]
                        _ensure_setup(code, kind, emitter, caches, stamps, t, light, stamp, px, py, pz, mx, my, mz,
                                      technique_parameter[t])
                        length = max(math.sqrt(mx * mx + my * my + mz * mz), 1e-12)
                        cosine = (wx * mx + wy * my + wz * mz) / length
                        density = parallel_pdf(caches, t, light, technique_parameter[t], distance, cosine)
                    pdf[t] += weight * density
            for t in range(techniques):
                pdf_out[p, s, t] = pdf[t]
            # 3. queue the ray if it can see an emitter
            if not trace:
                continue
            if round32:
                cosine = float(np.float32(np.float32(wx) * np.float32(nx) + np.float32(wy) * np.float32(ny))
                               + np.float32(wz) * np.float32(nz))
            else:
                cosine = wx * nx + wy * ny + wz * nz
            cosines[s] = cosine
            f_out[p, s, 0] = 0.0
            f_out[p, s, 1] = 0.0
            f_out[p, s, 2] = 0.0
            if cosine > 0.0 and crossed:
                queue[queued] = s
                queued += 1
        # 4. closest hits of the queued rays, 8 at a time, and f
        ox, oy, oz = np.float32(px), np.float32(py), np.float32(pz)
        for start in range(0, queued, PACKET):
            lanes = min(PACKET, queued - start)
            for lane in range(PACKET):
                s = queue[start + min(lane, lanes - 1)]
                valid[lane] = -1 if lane < lanes else 0
                packet[_ORG + lane] = ox
                packet[_ORG + PACKET + lane] = oy
                packet[_ORG + 2 * PACKET + lane] = oz
                packet[_TNEAR + lane] = 0.0
                packet[_DIR + lane] = directions[s, 0]
                packet[_DIR + PACKET + lane] = directions[s, 1]
                packet[_DIR + 2 * PACKET + lane] = directions[s, 2]
                packet[_TIME + lane] = 0.0
                packet[_TFAR + lane] = np.inf
                packet_bits[_MASK + lane] = _INVALID
                packet_bits[_ID + lane] = 0
                packet_bits[_FLAGS + lane] = 0
                packet_bits[_PRIM + lane] = _INVALID
                packet_bits[_GEOM + lane] = _INVALID
            rtc_intersect8(valid_address, scene_handle, packet_address, 0)
            for lane in range(lanes):
                if packet_bits[_GEOM + lane] == _INVALID:
                    continue
                light = triangle_light[packet_bits[_PRIM + lane]]
                if light < 0 or (restrict_light >= 0 and light != restrict_light):
                    continue
                s = queue[start + lane]
                wx32 = np.float32(directions[s, 0])
                wy32 = np.float32(directions[s, 1])
                wz32 = np.float32(directions[s, 2])
                facing = (wx32 * emitter_normal32[light, 0] + wy32 * emitter_normal32[light, 1]) \
                    + wz32 * emitter_normal32[light, 2]
                if not facing < 0.0:
                    continue
                wx, wy, wz = directions[s, 0], directions[s, 1], directions[s, 2]
                cosine = cosines[s]
                scalar = brdf_scalar(e, rx, ry, rz, cosine, wx, wy, wz) * cosine
                if round32:
                    scalar = float(np.float32(scalar))
                for c in range(3):
                    f_out[p, s, c] = radiance[light, c] * scalar * albedo[p, c]
    return 0
