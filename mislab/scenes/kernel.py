"""The compiled render path: one pass over the samples of a pixel block (numba, GIL released).

For every shading point of a block and every one of its K * M samples, :func:`render_block`

1. draws the sample's uniforms (SplitMix64, one stream per point from the block's seed; or takes them
   from the caller) and maps them to a direction (:mod:`mislab.techniques.kernels`: the light choice by
   inverse CDF of the technique's light weights, then its point sampler; or the BSDF lobe). Spherical
   samples of a point are mapped together (structure of arrays: the float64 units' throughput, not
   their latency);
2. rounds the direction to the output dtype and evaluates EVERY technique's pdf there: the BSDF lobe
   pdf, and for light-mixture techniques sum_l w_l(x) p_l(w) over the emitters whose front the ray
   crosses. The emitters are walked one by one over all samples of the point (two short loops per
   emitter): no [P, S, L] temporaries; per (point, emitter) set-ups (spherical rectangle, clipped
   Parallel polygon) are computed once per point, for the emitters a sample needs -- with at most
   ``kernels.SETUP_LANES`` quad emitters the spherical set-ups of all of them at once, in a vectorized loop
   (staircase-2: 6 rectangles in ~150 ns per point instead of ~360 ns one by one). The same walk finds
   the NEAREST emitter each direction crosses. With many emitters (from
   ``compiled.EMITTER_QUERY_FROM``) the walk is replaced by an emitter query: embree lists the
   emitters (slightly enlarged) each direction crosses (``rtcIntersect1`` with a filter function that
   records every hit), and only those are tested, in emitter order, with the walk's arithmetic -- the
   same numbers;
3. traces ONE shadow ray per direction that is above the surface and crosses an emitter's front, from
   the point to (1 - SHADOW_EPSILON) x the distance of the nearest emitter crossed, with embree
   (``rtcOccluded8``, packets of the rays of one point). Any other direction has f = 0 whatever it hits
   and is not traced. The ray/emitter test is the pdfs' (with its edge band around each emitter, a
   superset of embree's triangle hits), so f agrees with the torch path's closest-hit f except for
   directions within the edge band (relative width ~1e-14 in float64, ~1e-5 in float32) and for
   geometry within SHADOW_EPSILON (1e-3) relative distance in front of an emitter;
4. f(w) = Le(that emitter) * brdf(w) * (n . w) when the shadow ray is not blocked
   (:mod:`mislab.scenes.integrand`).

For the same uniforms (``kernel_uniforms``, the torch path's draws) the result is the torch path's
(f, pdf) to rounding (tests/test_render_kernels.py). Arithmetic is float64; directions are rounded to
the output dtype (float32 or float64) before pdfs, f and the ray (float32, as embree) are evaluated.
Memory: the outputs, and per call O(N L) weights and set-up caches and O(K M) per-point scratch --
independent of the number of points in the block beyond its outputs.

Emitter kinds: :data:`mislab.techniques.kernels.EMITTER_QUAD` today; a new kind adds its branch to
``emitter_contains`` and to each sampler's set-up and sample functions (``kernels.py``), nothing here.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mislab import numba_cache
from mislab.scenes import embree as _embree_module
from mislab.techniques import geometry as _geometry_module
from mislab.techniques import kernel_forms as _kernel_forms_module
from mislab.techniques import kernels as _technique_kernels_module
from mislab.scenes.embree import (HIT_CONTEXT_WORDS, PACKET, RTC_FEATURE_FLAG_ALL, RTC_RAY_QUERY_FLAG_INVOKE_ARGUMENT_FILTER,
                                  rtc_intersect1, rtc_occluded8)
from mislab.techniques.kernels import (
    CACHE_COLUMNS,
    EMITTER_QUAD,
    EMITTER_TRIANGLE,
    SETUP_INPUTS,
    SETUP_LANES,
    SPHERICAL_WORDS,
    TECHNIQUE_BSDF,
    TECHNIQUE_PARALLEL,
    TECHNIQUE_SPHERICAL,
    TECHNIQUE_UNIFORM_AREA,
    bsdf_lobe_axis,
    brdf_scalar,
    emitter_contains,
    lobe_pdf,
    sample_uniform_area,
    parallel_pdf,
    parallel_setup,
    sample_lobe,
    sample_parallel,
    safe_normalize,
    spherical_directions_batch,
    uniform_area_direction,
    spherical_setup,
    spherical_setup_inputs,
    spherical_setup_lanes,
)

# the kernels below inline compiled code and constants of these modules: their edits must invalidate the cache
numba_cache.refresh_dependent_cache(__file__, [module.__file__ for module in (
    _technique_kernels_module, _geometry_module, _kernel_forms_module, _embree_module)])

__all__ = ["render_block"]

_INVALID = 0xFFFFFFFF
_INVALID_CONTEXT = np.uint64(0xFFFFFFFFFFFFFFFF)  # RTCRayQueryContext: instID, instPrimID invalid
# float32-word offsets in RTCRayHit8 (mislab.scenes.embree.ray_packet_layout)
_ORG, _TNEAR, _DIR, _TIME, _TFAR, _MASK, _ID, _FLAGS, _PRIM, _GEOM = (PACKET * word for word in (0, 3, 4, 7, 8, 9, 10, 11, 17, 18))
_PACKET_WORDS = 20 * PACKET


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)


@njit(cache=True, error_model="numpy")
def _mix(z):
    """SplitMix64's output function (Steele, Lea and Flood 2014)."""
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


@njit(cache=True, error_model="numpy")
def _stream_start(seed, point):
    """The SplitMix64 state of point ``point``'s stream (a hash of the block seed and the index)."""
    return _mix(np.uint64(seed) ^ (np.uint64(point) * _GOLDEN + _GOLDEN))


@njit(cache=True, error_model="numpy")
def _uniform(state):
    """(next state, a uniform double in [0, 1) with 53 random bits): SplitMix64."""
    state = state + _GOLDEN
    return state, float(_mix(state) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True, error_model="numpy")
def _light_terms(kind, emitter, light, px, py, pz, band, light_terms, term_stamps, stamp):
    """Words 1-4 of light_terms[light] at x (the offsets along grad_u, grad_v and the edge band),
    on the emitter's first test at a point (``term_stamps[light] != stamp``)."""
    ox, oy, oz = emitter[light, 0] - px, emitter[light, 1] - py, emitter[light, 2] - pz
    light_terms[light, 1] = ox * emitter[light, 12] + oy * emitter[light, 13] + oz * emitter[light, 14]
    light_terms[light, 2] = ox * emitter[light, 15] + oy * emitter[light, 16] + oz * emitter[light, 17]
    reach = math.sqrt(ox * ox + oy * oy + oz * oz) + emitter[light, 19] + emitter[light, 20]
    if kind == EMITTER_TRIANGLE:  # one band for the three edges: that of the shortest (emitter_crossings)
        light_terms[light, 3] = band * reach / emitter[light, 26]
        light_terms[light, 4] = light_terms[light, 3]
    else:
        light_terms[light, 3] = band * reach / emitter[light, 19]
        light_terms[light, 4] = band * reach / emitter[light, 20]
    term_stamps[light] = stamp


@njit(cache=True, error_model="numpy")
def _grid_row(grid_cells, grid_bounds, t, px, py, pz, round32):
    """Row of grid_table of the cell of x in technique t's grid (GridLightSelection.cell_index, with the
    same arithmetic in the output dtype: (x - low) / extent * resolution, floored, clamped; an axis of
    zero extent is cell 0)."""
    index = 0
    for axis in range(3):
        resolution = grid_cells[t, axis]
        coordinate = px if axis == 0 else (py if axis == 1 else pz)
        low, high = grid_bounds[t, 0, axis], grid_bounds[t, 1, axis]
        if round32:
            extent32 = np.float32(high) - np.float32(low)
            scaled = float((np.float32(coordinate) - np.float32(low)) / extent32 * np.float32(resolution)) \
                if extent32 > 0 else 0.0
        else:
            extent = high - low
            scaled = (coordinate - low) / extent * resolution if extent > 0 else 0.0
        cell = min(max(int(math.floor(scaled)), 0), resolution - 1) if scaled == scaled else 0
        index = index * resolution + cell
    return grid_cells[t, 3] + index


@njit(cache=True, error_model="numpy")
def _compute_setup(code, kind, emitter, caches, stamps, t, light, stamp, px, py, pz, mx, my, mz, parameter):
    """Fill caches[t, light] with the (point, emitter) set-up of cache slot t (a cache miss: the kernel
    checks ``stamps[t, light] == stamp`` before calling, so arrays cross a call only on a miss)."""
    if code == TECHNIQUE_SPHERICAL:
        spherical_setup(kind, emitter, light, px, py, pz, caches, t, light)
    elif code == TECHNIQUE_PARALLEL:
        parallel_setup(kind, emitter, light, px, py, pz, mx, my, mz, parameter, caches, t, light)
    stamps[t, light] = stamp


@njit(cache=True, nogil=True, error_model="numpy")
def render_block(position, normal, wo, albedo, exponent, uniforms, seeds, sample_technique, technique_code,
                 technique_parameter, technique_slot, weights, restrict_weights, grid_cells, grid_bounds, grid_table,
                 plane_normal, emitter_kind, emitter,
                 radiance, scene_handle, band, round32, restrict_lights, trace, shadow_epsilon, f_out, f_offsets,
                 f_point_stride, pdf_out, pdf_offsets, pdf_point_stride,
                 directions_out, directions_in, emitter_query, filter_address, emitter_of_triangle, first_point):
    """Samples, pdfs and f of one pixel block for Q problems of its points (see the module docstring): Q = 1
    for one problem per pixel; per-light problems (Veach, Sec. 8.4) have one per light, with techniques of
    the same compiled forms. Problem q's numbers are those of a call with problem q alone: what depends on
    the point only (the BSDF lobe, the ray/emitter test's per-point terms, the eager spherical set-ups) is
    computed once per point for all Q (veach-mis, 4 problems: ~Q times less of that work per point).

    Per problem q (first axis): uniforms [Q, P, S, 3] or [Q, 0, S, 3], seeds [Q] uint64, weights [Q, N, P, L]
    (or [Q, N, 0, L]), restrict_weights [Q, N], grid_cells [Q, N, 4], grid_bounds [Q, N, 2, 3], plane_normal
    [Q, N, P, 3] (or [Q, N, 0, 3]), restrict_lights [Q], f_offsets [Q] and pdf_offsets [Q] (int64); below,
    each is described for one problem (without its first axis). directions_out and directions_in: only with
    Q = 1 (else [0, S, 3]).

    position, normal, wo, albedo [P, 3], exponent [P]: the shading points (float64).
    uniforms [P, S, 3] float64: per sample the technique's uniforms (S = K * M, sample s belongs to
        technique ``sample_technique[s % M]``; word 0 is the light-choice uniform of light techniques);
        or [0, S, 3]: the kernel draws them itself, 3 per sample, from a SplitMix64 stream per point
        seeded by the problem's seed and the point's index in the block, ``first_point + p`` for the p-th point
        given (:func:`_uniform`; ``first_point`` > 0: a part of a block, with the block's numbers).
    technique_code [N] (mislab.techniques.kernels.TECHNIQUE_*), technique_parameter [N] (spherical:
        min_solid_angle, parallel: clip_epsilon), technique_slot [N]: the set-up cache of the technique
        (techniques whose point samplers have equal set-ups share one), weights [N, P, L] float64 (light
        techniques' light weights), restrict_weights [N] bool: technique t's weights are its light
        selection, to be restricted to the emitters its sampler can sample from x (x in front; Parallel:
        a non-empty projection) and renormalized (LightTechnique.effective_probabilities), else final;
        grid_cells [N, 4] int64: technique t's selection is a grid of cells (GridLightSelection) when
        grid_cells[t, 0] > 0 -- resolution rx ry rz in words 0:3, its first row in grid_table in word 3 --;
        the kernel then looks the point's cell up itself (:func:`_grid_row`; weights[t] is not read);
        grid_bounds [N, 2, 3] float64 (the grid's box, in the output dtype), grid_table [rows, L] float64
        (every grid's rows, in the output dtype).
        plane_normal [N, P, 3] (parallel techniques' projection-plane normals).
    emitter_kind [L], emitter [L, EMITTER_COLUMNS], radiance [L, 3] float64.
    scene_handle: the embree scene (EmbreeTriangles.handle: every triangle, emitters included).
    band: the edge band (kernels.band_epsilon of the output dtype); round32: output dtype is float32;
    restrict_lights: -1, or the emitter whose contribution alone f keeps (per-light problems);
    trace: False skips the rays and f (f is left untouched; for pdf tests); shadow_epsilon: the
        shadow ray ends at (1 - shadow_epsilon) x the distance of the emitter.
    f_out, pdf_out: flat buffers (float32 or float64) holding f [P, S, 3] and pdf [P, S, N] with any stride
        between points: f of sample s of point p at f_out[f_offsets[q] + p f_point_stride + 3 s + c], its pdfs
        at pdf_out[pdf_offsets[q] + p pdf_point_stride + N s + t] (rows of a larger output, e.g. one light's
        problem inside [P, L, S, ...], written in place); directions_out [P, S, 3] or [0, S, 3].
    directions_in [P, S, 3] float64: evaluate pdfs and f at these directions instead of sampling (the
        uniforms are then not used; tests), or [0, S, 3].
    emitter_query: 0 -- walk every emitter for every sample (few emitters); or an embree scene of the
        emitters (slightly enlarged, ``collect_hits``) queried per sample for the emitters its direction
        crosses (many emitters: the cost per sample then grows with the emitters crossed, not with L);
        filter_address: embree.collect_hits_filter(); emitter_of_triangle [T_e] int64: the emitter of
        each triangle of that scene. Both modes test the same candidates with the same arithmetic, in
        emitter order: the same numbers.
    """
    points = position.shape[0]
    problems = seeds.shape[0]
    samples = uniforms.shape[2]
    draw = uniforms.shape[1] == 0
    given = directions_in.shape[0] > 0
    per_iteration = sample_technique.shape[0]
    techniques = technique_code.shape[0]
    lights = emitter.shape[0]
    keep_directions = directions_out.shape[0] > 0
    slots = 0
    has_bsdf = False
    for t in range(techniques):
        has_bsdf = has_bsdf or technique_code[t] == TECHNIQUE_BSDF
        slots = max(slots, technique_slot[t] + 1)
    caches = np.zeros((slots, lights, CACHE_COLUMNS))
    stamps = np.zeros((slots, lights), dtype=np.int64)
    cdf = np.zeros((techniques, lights))
    final_weights = np.zeros((techniques, lights))
    total = np.zeros(techniques)
    last_positive = np.zeros(techniques, dtype=np.int64)
    light_terms = np.zeros((lights, 6))  # per point: (corner - x) . (cross, grad_u, grad_v), tol_u, tol_v, front
    term_stamps = np.zeros(lights, dtype=np.int64)
    # the emitter query: one RTCRayHit (16-byte aligned), its context and arguments, the hit buffer
    query_storage = np.zeros(32 + 4, dtype=np.float32)
    query_offset = (4 - (query_storage.ctypes.data // 4) % 4) % 4
    query_ray = query_storage[query_offset:query_offset + 32]
    query_bits = query_ray.view(np.uint32)
    query_hits = np.zeros(64, dtype=np.uint32)
    query_context = np.zeros(HIT_CONTEXT_WORDS, dtype=np.uint64)
    query_context[0] = _INVALID_CONTEXT
    query_context[1] = np.uint64(query_hits.ctypes.data)
    query_context[2] = np.uint64(query_hits.shape[0])
    # RTCIntersectArguments: flags | feature_mask << 32, context, filter, intersect, minWidthDistanceFactor
    query_arguments = np.zeros(6, dtype=np.uint64)
    query_arguments[0] = np.uint64(RTC_RAY_QUERY_FLAG_INVOKE_ARGUMENT_FILTER) | (np.uint64(RTC_FEATURE_FLAG_ALL)
                                                                                 << np.uint64(32))
    query_arguments[1] = np.uint64(query_context.ctypes.data)
    query_arguments[2] = np.uint64(filter_address)
    query_ray_address = np.uint64(query_ray.ctypes.data)
    query_arguments_address = np.uint64(query_arguments.ctypes.data)
    candidate_lights = np.zeros(lights, dtype=np.int64)  # per sample: the emitters the query found, increasing
    direction_x = np.empty(samples)
    direction_y = np.empty(samples)
    direction_z = np.empty(samples)
    hit_distance = np.empty(samples)
    hit_cosine = np.empty(samples)
    cosines = np.empty(samples)
    pdf = np.empty((techniques, samples))
    nearest_distance = np.empty(samples)
    nearest_light = np.empty(samples, dtype=np.int64)
    queue = np.empty(samples, dtype=np.int64)
    plane_unit = np.zeros((techniques, 3))
    batch_sample = np.empty(samples, dtype=np.int64)
    batch_slot = np.empty(samples, dtype=np.int64)
    batch_light = np.empty(samples, dtype=np.int64)
    batch_terms = np.empty((18, samples))
    batch_u0 = np.empty(samples)
    batch_u1 = np.empty(samples)
    batch_x = np.empty(samples)
    batch_y = np.empty(samples)
    batch_z = np.empty(samples)
    technique_of_sample = np.empty(samples, dtype=np.int64)
    for s in range(samples):
        technique_of_sample[s] = sample_technique[s % per_iteration]
    # one 64-byte aligned RTCRay8 and valid mask
    packet_storage = np.zeros(_PACKET_WORDS + 16, dtype=np.float32)
    offset = (16 - (packet_storage.ctypes.data // 4) % 16) % 16
    packet = packet_storage[offset:offset + _PACKET_WORDS]
    packet_bits = packet.view(np.uint32)
    valid_storage = np.zeros(PACKET + 16, dtype=np.int32)
    valid_offset = (16 - (valid_storage.ctypes.data // 4) % 16) % 16
    valid = valid_storage[valid_offset:valid_offset + PACKET]
    valid_address = valid.ctypes.data
    packet_address = packet.ctypes.data
    for lane in range(PACKET):  # the fields that stay the same for every ray (embree writes only tfar)
        packet[_TNEAR + lane] = 0.0
        packet[_TIME + lane] = 0.0
        packet_bits[_MASK + lane] = _INVALID
        packet_bits[_ID + lane] = 0
        packet_bits[_FLAGS + lane] = 0
    # the spherical set-ups of every emitter at once per point (vectorized; few quad emitters), copied into
    # each spherical technique's cache slot: the samples then never set one up on their own
    spherical_slots = np.zeros(max(slots, 1), dtype=np.int64)
    spherical_slot_count = 0
    for t in range(techniques):
        if technique_code[t] == TECHNIQUE_SPHERICAL:
            known = False
            for j in range(spherical_slot_count):
                known = known or spherical_slots[j] == technique_slot[t]
            if not known:
                spherical_slots[spherical_slot_count] = technique_slot[t]
                spherical_slot_count += 1
    eager_setups = spherical_slot_count > 0 and 0 < lights <= SETUP_LANES
    for light in range(lights):
        eager_setups = eager_setups and emitter_kind[light] == EMITTER_QUAD
    setup_inputs = np.empty((SETUP_INPUTS, SETUP_LANES))  # constant shapes: the set-up loop vectorizes
    setup_terms = np.empty((SPHERICAL_WORDS, SETUP_LANES))
    setup_lanes = spherical_setup_inputs(emitter, lights, setup_inputs) if eager_setups else 0
    for p in range(points):
        # what depends on the point alone is computed once for its Q problems: the lobe, the ray/emitter test's
        # per-point terms (light_terms, stamped per point) and the eager spherical set-ups
        point_stamp = p + 1
        px, py, pz = position[p, 0], position[p, 1], position[p, 2]
        nx, ny, nz = normal[p, 0], normal[p, 1], normal[p, 2]
        e = exponent[p]
        ax, ay, az, k, rx, ry, rz = bsdf_lobe_axis(nx, ny, nz, wo[p, 0], wo[p, 1], wo[p, 2], e)
        # the ray/emitter test's per-point terms (geometry.intersect_lights: the [P, 1, L] part): which
        # emitters x is in front of, for all; the rest (_light_terms) when an emitter is first tested
        for light in range(lights):
            numer = (emitter[light, 0] - px) * emitter[light, 9] + (emitter[light, 1] - py) * emitter[light, 10] \
                + (emitter[light, 2] - pz) * emitter[light, 11]
            light_terms[light, 0] = numer
            light_terms[light, 5] = 1.0 if numer < 0.0 else 0.0
        if eager_setups:
            spherical_setup_lanes(setup_lanes, setup_inputs, px, py, pz, setup_terms)
        for q in range(problems):
            # problem q: its streams, selections, restriction and outputs; the techniques' set-up caches are
            # stamped per point AND problem (a Parallel technique's plane normal is its problem's)
            stamp = p * problems + q + 1
            f_base = f_offsets[q] + p * f_point_stride
            pdf_base = pdf_offsets[q] + p * pdf_point_stride
            state = _stream_start(seeds[q], first_point + p)
            uniforms_q, weights_q, restrict_q = uniforms[q], weights[q], restrict_weights[q]
            grid_cells_q, grid_bounds_q, plane_normal_q = grid_cells[q], grid_bounds[q], plane_normal[q]
            restrict_light = restrict_lights[q]
            if eager_setups:
                for j in range(spherical_slot_count):
                    slot = spherical_slots[j]
                    for light in range(lights):
                        for word in range(SPHERICAL_WORDS):
                            caches[slot, light, word] = setup_terms[word, light]
                        stamps[slot, light] = stamp
            # every light technique's weights w_l(x) at this point, and their CDF
            for t in range(techniques):
                code = technique_code[t]
                if code == TECHNIQUE_BSDF:
                    continue
                if code == TECHNIQUE_PARALLEL:
                    mx, my, mz = plane_normal_q[t, p, 0], plane_normal_q[t, p, 1], plane_normal_q[t, p, 2]
                    length = max(math.sqrt(mx * mx + my * my + mz * mz), 1e-12)
                    plane_unit[t, 0], plane_unit[t, 1], plane_unit[t, 2] = mx / length, my / length, mz / length
                restricted_total = 0.0
                row = _grid_row(grid_cells_q, grid_bounds_q, t, px, py, pz, round32) if grid_cells_q[t, 0] > 0 else -1
                for light in range(lights):
                    value = weights_q[t, p, light] if row < 0 else grid_table[row, light]
                    if restrict_q[t]:
                        able = light_terms[light, 5] != 0.0
                        if able and code == TECHNIQUE_PARALLEL and value != 0.0:
                            slot = technique_slot[t]
                            if stamps[slot, light] != stamp:
                                _compute_setup(code, emitter_kind[light], emitter, caches, stamps, slot, light, stamp,
                                               px, py, pz, plane_normal_q[t, p, 0], plane_normal_q[t, p, 1],
                                               plane_normal_q[t, p, 2], technique_parameter[t])
                            able = caches[slot, light, 30] > 0.0
                        value = value if able else 0.0
                        restricted_total += value
                    final_weights[t, light] = value
                if restrict_q[t]:
                    for light in range(lights):
                        final_weights[t, light] = final_weights[t, light] / restricted_total if restricted_total > 0.0 \
                            else 0.0
                running = 0.0
                last = 0
                for light in range(lights):
                    value = final_weights[t, light]
                    running += value
                    cdf[t, light] = running
                    if value > 0.0:
                        last = light
                total[t] = running
                last_positive[t] = last
            # 1. every sample's direction, rounded to the output dtype. Spherical samples are gathered and
            # sampled together (spherical_local_batch), the others one by one.
            batched = 0
            for s in range(samples):
                if given:
                    direction_x[s], direction_y[s], direction_z[s] = directions_in[p, s, 0], directions_in[p, s, 1], \
                        directions_in[p, s, 2]
                    continue
                t = technique_of_sample[s]
                code = technique_code[t]
                if draw:
                    state, u0 = _uniform(state)
                    state, u1 = _uniform(state)
                    state, u2 = _uniform(state)
                else:
                    u0, u1, u2 = uniforms_q[p, s, 0], uniforms_q[p, s, 1], uniforms_q[p, s, 2]
                if code == TECHNIQUE_BSDF:
                    wx, wy, wz = sample_lobe(ax, ay, az, k, u1, u2)
                elif not total[t] > 0.0:
                    wx, wy, wz = nx, ny, nz  # the technique cannot sample here: the normal, pdf 0
                else:
                    # inverse-CDF light choice (light_selection.choose_lights; no array crosses a call): the first
                    # light whose CDF exceeds u * total = the number of CDF values <= u * total
                    target = u0 * cdf[t, lights - 1]
                    if lights <= 16:  # branch-free count (a binary search mispredicts its branches)
                        low = 0
                        for light in range(lights):
                            low += 1 if cdf[t, light] <= target else 0
                    else:
                        low = 0
                        high = lights
                        while low < high:
                            middle = (low + high) // 2
                            if cdf[t, middle] > target:
                                high = middle
                            else:
                                low = middle + 1
                    light = min(low, last_positive[t])
                    kind = emitter_kind[light]
                    if code == TECHNIQUE_UNIFORM_AREA:
                        wx, wy, wz = uniform_area_direction(
                            kind, emitter[light, 0], emitter[light, 1], emitter[light, 2], emitter[light, 3],
                            emitter[light, 4], emitter[light, 5], emitter[light, 6], emitter[light, 7],
                            emitter[light, 8],
                            px, py, pz, nx, ny, nz, u1, u2)
                    else:
                        slot = technique_slot[t]
                        mx, my, mz = plane_normal_q[t, p, 0], plane_normal_q[t, p, 1], plane_normal_q[t, p, 2]
                        if stamps[slot, light] != stamp:
                            _compute_setup(code, kind, emitter, caches, stamps, slot, light, stamp, px, py, pz,
                                           mx, my, mz,
                                           technique_parameter[t])
                        if code == TECHNIQUE_PARALLEL:
                            wx, wy, wz = sample_parallel(caches, slot, light, mx, my, mz, u1, u2)
                        else:
                            solid_angle = caches[slot, light, 9]
                            if solid_angle >= technique_parameter[t] and solid_angle > 0.0:
                                batch_sample[batched] = s
                                batch_slot[batched] = slot
                                batch_light[batched] = light
                                for word in range(9):
                                    batch_terms[word, batched] = caches[slot, light, word]
                                for word in range(9):
                                    batch_terms[9 + word, batched] = caches[slot, light, 10 + word]
                                batch_u0[batched] = u1
                                batch_u1[batched] = u2
                                batched += 1
                                continue
                            wx, wy, wz = uniform_area_direction(
                                kind, emitter[light, 0], emitter[light, 1], emitter[light, 2], emitter[light, 3],
                                emitter[light, 4], emitter[light, 5], emitter[light, 6], emitter[light, 7],
                                emitter[light, 8], px, py, pz, nx, ny, nz, u1, u2)
                direction_x[s], direction_y[s], direction_z[s] = wx, wy, wz
            if batched > 0:
                spherical_directions_batch(batched, batch_terms, batch_u0, batch_u1, nx, ny, nz, batch_x, batch_y,
                                           batch_z)
                for j in range(batched):
                    s = batch_sample[j]
                    wx, wy, wz = batch_x[j], batch_y[j], batch_z[j]
                    if not (math.isfinite(wx) and math.isfinite(wy) and math.isfinite(wz)):
                        light = batch_light[j]
                        wx, wy, wz = sample_uniform_area(emitter_kind[light], emitter, light, px, py, pz, nx, ny, nz,
                                                         batch_u0[j], batch_u1[j])
                    direction_x[s], direction_y[s], direction_z[s] = wx, wy, wz
            for s in range(samples):
                wx, wy, wz = direction_x[s], direction_y[s], direction_z[s]
                if round32:
                    wx, wy, wz = float(np.float32(wx)), float(np.float32(wy)), float(np.float32(wz))
                    direction_x[s], direction_y[s], direction_z[s] = wx, wy, wz
                if keep_directions:
                    directions_out[p, s, 0], directions_out[p, s, 1], directions_out[p, s, 2] = wx, wy, wz
                for t in range(techniques):
                    pdf[t, s] = 0.0
                if has_bsdf:
                    density = lobe_pdf(ax, ay, az, k, wx, wy, wz)
                    for t in range(techniques):
                        if technique_code[t] == TECHNIQUE_BSDF:
                            pdf[t, s] = density
                nearest_distance[s] = np.inf
                nearest_light[s] = -1
            # 2. the light techniques' pdfs: sum over the emitters each direction crosses (front side), light by
            # light over all samples of the point (two short loops per emitter, no [S, L] temporaries)
            for light in range(lights if emitter_query == 0 else 0):  # (with a query: per sample, below)
                if light_terms[light, 5] == 0.0:
                    continue  # x is not in front of the emitter: no direction hits its front
                if term_stamps[light] != point_stamp:
                    _light_terms(emitter_kind[light], emitter, light, px, py, pz, band, light_terms, term_stamps,
                                 point_stamp)
                kind = emitter_kind[light]
                cx, cy, cz = emitter[light, 9], emitter[light, 10], emitter[light, 11]
                gux, guy, guz = emitter[light, 12], emitter[light, 13], emitter[light, 14]
                gvx, gvy, gvz = emitter[light, 15], emitter[light, 16], emitter[light, 17]
                numer, offset_u, offset_v = light_terms[light, 0], light_terms[light, 1], light_terms[light, 2]
                tol_u, tol_v = light_terms[light, 3], light_terms[light, 4]
                area, inverse_length = emitter[light, 21], emitter[light, 25]
                crossed = 0
                for s in range(samples):
                    wx, wy, wz = direction_x[s], direction_y[s], direction_z[s]
                    denom = wx * cx + wy * cy + wz * cz
                    distance = numer / denom
                    u = distance * (wx * gux + wy * guy + wz * guz) - offset_u
                    v = distance * (wx * gvx + wy * gvy + wz * gvz) - offset_v
                    inside = (denom < 0.0) and emitter_contains(kind, u, v, tol_u, tol_v)
                    hit_distance[s] = distance if inside else np.inf
                    hit_cosine[s] = -denom * inverse_length
                    closer = inside and distance < nearest_distance[s]
                    nearest_distance[s] = distance if closer else nearest_distance[s]
                    nearest_light[s] = light if closer else nearest_light[s]
                    crossed += 1 if inside else 0
                if crossed == 0:
                    continue
                for t in range(techniques):
                    code = technique_code[t]
                    if code == TECHNIQUE_BSDF:
                        continue
                    weight = final_weights[t, light]
                    if not weight > 0.0:
                        continue
                    spherical_constant = False
                    inverse_solid_angle = 0.0
                    projected_area = 0.0
                    if code != TECHNIQUE_UNIFORM_AREA:
                        slot = technique_slot[t]
                        if stamps[slot, light] != stamp:
                            _compute_setup(code, kind, emitter, caches, stamps, slot, light, stamp, px, py, pz,
                                           plane_normal_q[t, p, 0], plane_normal_q[t, p, 1], plane_normal_q[t, p, 2],
                                           technique_parameter[t])
                        if code == TECHNIQUE_SPHERICAL:
                            solid_angle = caches[slot, light, 9]
                            spherical_constant = solid_angle >= technique_parameter[t] and solid_angle > 0.0
                            inverse_solid_angle = 1.0 / max(solid_angle, 1e-300)
                        else:
                            projected_area = caches[slot, light, 30]
                    if spherical_constant:  # 1 / Omega on every hit
                        value = weight * inverse_solid_angle
                        for s in range(samples):
                            pdf[t, s] += value if hit_distance[s] < np.inf else 0.0
                    elif code != TECHNIQUE_PARALLEL:  # uniform area: dist^2 / (area |cos_l|)
                        scale = weight / area
                        for s in range(samples):
                            distance = hit_distance[s]
                            pdf[t, s] += scale * distance * distance / hit_cosine[s] if distance < np.inf else 0.0
                    else:  # 1 / (A_proj (m . w)^3) where (y - x) . m >= clip_epsilon
                        mx, my, mz = plane_unit[t, 0], plane_unit[t, 1], plane_unit[t, 2]
                        clip = technique_parameter[t]
                        for s in range(samples):
                            distance = hit_distance[s]
                            cosine = direction_x[s] * mx + direction_y[s] * my + direction_z[s] * mz
                            if distance < np.inf:
                                pdf[t, s] += weight * parallel_pdf(projected_area, clip, distance, cosine)
            if emitter_query != 0:
                ox32, oy32, oz32 = np.float32(px), np.float32(py), np.float32(pz)
                for s in range(samples):
                    wx, wy, wz = direction_x[s], direction_y[s], direction_z[s]
                    query_ray[0], query_ray[1], query_ray[2], query_ray[3] = ox32, oy32, oz32, 0.0
                    query_ray[4], query_ray[5], query_ray[6], query_ray[7] = wx, wy, wz, 0.0
                    query_ray[8] = np.inf
                    query_bits[9], query_bits[10], query_bits[11] = _INVALID, 0, 0
                    query_bits[17], query_bits[18] = _INVALID, _INVALID
                    query_context[3] = 0
                    rtc_intersect1(emitter_query, query_ray_address, query_arguments_address)
                    found = int(query_context[3])
                    candidates = 0
                    if found > query_hits.shape[0]:  # more crossings than the buffer holds: test every emitter
                        for light in range(lights):
                            candidate_lights[candidates] = light
                            candidates += 1
                    else:
                        for j in range(found):  # emitters in increasing order, each once (as the walk)
                            light = emitter_of_triangle[query_hits[j]]
                            place = candidates
                            while place > 0 and candidate_lights[place - 1] > light:
                                place -= 1
                            if place > 0 and candidate_lights[place - 1] == light:
                                continue
                            for move in range(candidates, place, -1):
                                candidate_lights[move] = candidate_lights[move - 1]
                            candidate_lights[place] = light
                            candidates += 1
                    for j in range(candidates):
                        light = candidate_lights[j]
                        if light_terms[light, 5] == 0.0:
                            continue
                        if term_stamps[light] != point_stamp:
                            _light_terms(emitter_kind[light], emitter, light, px, py, pz, band, light_terms,
                                         term_stamps, point_stamp)
                        kind = emitter_kind[light]
                        denom = wx * emitter[light, 9] + wy * emitter[light, 10] + wz * emitter[light, 11]
                        distance = light_terms[light, 0] / denom
                        u = distance * (wx * emitter[light, 12] + wy * emitter[light, 13] + wz * emitter[light, 14]) \
                            - light_terms[light, 1]
                        v = distance * (wx * emitter[light, 15] + wy * emitter[light, 16] + wz * emitter[light, 17]) \
                            - light_terms[light, 2]
                        if not ((denom < 0.0) and emitter_contains(kind, u, v, light_terms[light, 3],
                                                                   light_terms[light, 4])):
                            continue
                        if distance < nearest_distance[s]:
                            nearest_distance[s] = distance
                            nearest_light[s] = light
                        cos_light = -denom * emitter[light, 25]
                        for t in range(techniques):
                            code = technique_code[t]
                            if code == TECHNIQUE_BSDF:
                                continue
                            weight = final_weights[t, light]
                            if not weight > 0.0:
                                continue
                            # (the walk's expressions, operation for operation: the same numbers)
                            area_term = (weight / emitter[light, 21]) * distance * distance / cos_light
                            if code == TECHNIQUE_UNIFORM_AREA:
                                pdf[t, s] += area_term
                                continue
                            slot = technique_slot[t]
                            if stamps[slot, light] != stamp:
                                _compute_setup(code, kind, emitter, caches, stamps, slot, light, stamp, px, py, pz,
                                               plane_normal_q[t, p, 0], plane_normal_q[t, p, 1],
                                               plane_normal_q[t, p, 2],
                                               technique_parameter[t])
                            if code == TECHNIQUE_SPHERICAL:
                                solid_angle = caches[slot, light, 9]
                                if solid_angle >= technique_parameter[t] and solid_angle > 0.0:
                                    pdf[t, s] += weight * (1.0 / max(solid_angle, 1e-300))
                                else:
                                    pdf[t, s] += area_term
                            else:
                                cosine = wx * plane_unit[t, 0] + wy * plane_unit[t, 1] + wz * plane_unit[t, 2]
                                pdf[t, s] += weight * parallel_pdf(caches[slot, light, 30], technique_parameter[t],
                                                                   distance, cosine)
            for s in range(samples):
                for t in range(techniques):
                    pdf_out[pdf_base + techniques * s + t] = pdf[t, s]
            if not trace:
                continue
            # 3. f: a shadow ray towards the nearest emitter crossed (if it is the problem's and x sees it)
            queued = 0
            for s in range(samples):
                wx, wy, wz = direction_x[s], direction_y[s], direction_z[s]
                if round32:
                    cosine = float(np.float32(np.float32(wx) * np.float32(nx) + np.float32(wy) * np.float32(ny))
                                   + np.float32(wz) * np.float32(nz))
                else:
                    cosine = wx * nx + wy * ny + wz * nz
                cosines[s] = cosine
                f_out[f_base + 3 * s] = 0.0
                f_out[f_base + 3 * s + 1] = 0.0
                f_out[f_base + 3 * s + 2] = 0.0
                light = nearest_light[s]
                if cosine > 0.0 and light >= 0 and (restrict_light < 0 or light == restrict_light):
                    queue[queued] = s
                    queued += 1
            if queued > 0:  # the origin of every lane (embree writes only tfar)
                ox, oy, oz = np.float32(px), np.float32(py), np.float32(pz)
                for lane in range(PACKET):
                    packet[_ORG + lane] = ox
                    packet[_ORG + PACKET + lane] = oy
                    packet[_ORG + 2 * PACKET + lane] = oz
            for start in range(0, queued, PACKET):
                lanes = min(PACKET, queued - start)
                for lane in range(PACKET):
                    s = queue[start + min(lane, lanes - 1)]
                    valid[lane] = -1 if lane < lanes else 0
                    packet[_DIR + lane] = direction_x[s]
                    packet[_DIR + PACKET + lane] = direction_y[s]
                    packet[_DIR + 2 * PACKET + lane] = direction_z[s]
                    packet[_TFAR + lane] = nearest_distance[s] * (1.0 - shadow_epsilon)
                rtc_occluded8(valid_address, scene_handle, packet_address, 0)
                for lane in range(lanes):
                    if not packet[_TFAR + lane] >= 0.0:
                        continue  # occluded (tfar = -inf)
                    s = queue[start + lane]
                    light = nearest_light[s]
                    cosine = cosines[s]
                    scalar = brdf_scalar(e, rx, ry, rz, cosine, direction_x[s], direction_y[s], direction_z[s]) \
                        * cosine
                    if round32:
                        scalar = float(np.float32(scalar))
                    for c in range(3):
                        f_out[f_base + 3 * s + c] = radiance[light, c] * scalar * albedo[p, c]
    return 0
