"""Thread pools carry torch's thread-local state (mislab.parallel.map_in_threads), and the pixel-block
threads of sample_direct_illumination honour the caller's no_grad (the crash of
configs/design/parallel*.yaml on main: ``Can't call numpy() on Tensor that requires grad``)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from mislab.parallel import map_in_threads

pytestmark = pytest.mark.usefixtures("single_torch_thread")


def _modes(_):
    return torch.is_grad_enabled(), torch.is_inference_mode_enabled(), torch.get_num_threads()


def test_worker_threads_take_the_callers_grad_and_inference_mode():
    with torch.no_grad():
        assert {m[0] for m in map_in_threads(_modes, range(4), workers=2)} == {False}
    assert {m[0] for m in map_in_threads(_modes, range(4), workers=2)} == {True}
    with torch.inference_mode():
        assert {m[:2] for m in map_in_threads(_modes, range(4), workers=2)} == {(False, True)}


def test_worker_threads_use_the_requested_torch_threads_and_the_caller_keeps_its_own():
    previous = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        assert {m[2] for m in map_in_threads(_modes, range(4), workers=2, torch_threads=1)} == {1}
        assert torch.get_num_threads() == 2
        assert {m[2] for m in map_in_threads(_modes, range(4), workers=2)} == {2}   # default: the caller's
    finally:
        torch.set_num_threads(previous)


def test_worker_threads_persist_across_calls_and_nested_calls_do_not_deadlock():
    """The pool's threads are reused by later calls (no thread start per render), and a call made from
    inside a pool thread gets its own threads instead of waiting on the saturated shared pool."""
    import threading

    names = [set(map_in_threads(lambda _: threading.current_thread().name, range(8), 2)) for _ in range(3)]
    used = set().union(*names)
    assert threading.current_thread().name not in used
    assert 1 <= len(used) <= 2  # fresh threads per call: at least one new name per call

    def nested(item: int) -> list[int]:
        return map_in_threads(lambda x: x * item, range(3), 2)

    assert map_in_threads(nested, range(4), 2) == [[0, item, 2 * item] for item in range(4)]


def test_the_caller_takes_the_first_item_and_waits_for_the_others_on_an_error():
    """caller_takes_first: item 0 in the calling thread, the others on pool threads, results in order, the
    caller's modes and the requested torch threads everywhere; an error in the caller's item is raised only
    after the others' calls have returned (they may share the caller's data)."""
    import threading
    import time

    caller = threading.current_thread().name

    def where(item):
        return item, threading.current_thread().name, *_modes(item)

    with torch.no_grad():
        results = map_in_threads(where, range(3), 3, torch_threads=1, caller_takes_first=True)
    assert [r[0] for r in results] == [0, 1, 2]
    assert results[0][1] == caller and caller not in {r[1] for r in results[1:]}
    assert {r[2:] for r in results} == {(False, False, 1)}
    with torch.inference_mode():
        assert {r[2:4] for r in map_in_threads(where, range(3), 3, caller_takes_first=True)} == {(False, True)}
    previous = torch.get_num_threads()
    torch.set_num_threads(2)
    try:  # the caller's own item too runs with the requested torch threads, and the caller gets its own back
        assert {r[4] for r in map_in_threads(where, range(3), 3, torch_threads=1, caller_takes_first=True)} == {1}
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(previous)
    nested = map_in_threads(lambda item: map_in_threads(lambda x: x + item, range(3), 2), range(2), 2,
                            caller_takes_first=True)  # the caller's nested call gets threads of its own
    assert nested == [[0, 1, 2], [1, 2, 3]]
    finished = []

    def failing(item):
        if item == 0:
            raise RuntimeError("the caller's item failed")
        time.sleep(0.2)
        finished.append(item)
        return item

    with pytest.raises(RuntimeError, match="the caller's item failed"):
        map_in_threads(failing, range(2), 2, caller_takes_first=True)
    assert finished == [1]
    with pytest.raises(ValueError, match="pool item"):
        map_in_threads(lambda item: item if item == 0 else (_ for _ in ()).throw(ValueError("pool item")),
                       range(2), 2, caller_takes_first=True)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_a_forked_child_gets_its_own_pool_threads():
    """The persistent pool's threads do not exist in a forked child: its calls must not wait on them."""
    script = textwrap.dedent("""
        import os
        import signal
        from mislab.parallel import map_in_threads
        assert map_in_threads(lambda x: x + 1, range(4), 2) == [1, 2, 3, 4]
        pid = os.fork()
        if pid == 0:
            signal.alarm(30)  # a hung child ends itself
            os._exit(0 if map_in_threads(lambda x: 2 * x, range(4), 2) == [0, 2, 4, 6] else 3)
        assert os.waitpid(pid, 0)[1] == 0
    """)
    completed = subprocess.run([sys.executable, "-c", script], timeout=60, capture_output=True, text=True,
                               env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    assert completed.returncode == 0, completed.stderr


def test_results_keep_item_order_and_errors_reach_the_caller():
    assert map_in_threads(lambda x: x * x, range(7), workers=3) == [x * x for x in range(7)]

    def fail(x):
        raise KeyError(x)

    with pytest.raises(KeyError):
        map_in_threads(fail, range(3), workers=2)
    with pytest.raises(ValueError, match="workers"):
        map_in_threads(_modes, range(3), workers=0)


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_map_blocks_split_tail_cuts_the_last_blocks_into_parts_with_their_block_generators(workers):
    """split_tail: whole blocks, then the last ``workers`` blocks in parts; every item once; a part gets its
    block's generator (a new one with the block's seed) and its first item's place in the block."""
    from mislab.parallel import map_blocks, piece_plan

    def piece(rows, generator, first):
        return rows.start, rows.stop, first, float(torch.rand(1, generator=generator))

    pieces = map_blocks(piece, 100, 7, torch.Generator().manual_seed(0), workers=workers, split_tail=True)
    blocks = map_blocks(lambda rows, generator: (rows.start, float(torch.rand(1, generator=generator))),
                        100, 7, torch.Generator().manual_seed(0), workers=1)
    draw_of_block = {start: draw for start, draw in blocks}
    assert [i for start, stop, _, _ in pieces for i in range(start, stop)] == list(range(100))  # item order
    for start, stop, first, draw in pieces:
        assert draw == draw_of_block[start - first] and (start - first) % 7 == 0
    planned, _ = piece_plan(list(range(0, 100, 7)), 7, 100, workers, True)
    assert [(start, stop, first) for start, stop, first, _ in pieces] == [
        (items.start, items.stop, first) for items, _, first in planned]
    assert map_blocks(piece, 5, 7, torch.Generator().manual_seed(0), workers=2, split_tail=True)[0][:3] == (0, 5, 0)


@pytest.mark.parametrize("workers", [1, 2, 3, 4])
def test_piece_plan_halves_the_last_blocks_and_hands_out_the_largest_parts_first(workers):
    """The last ``workers`` blocks in parts of 1/2, 1/4, ..., 1/2^h, 1/2^h (h = ceil(log2(4 workers))); the
    threads take the whole blocks in order, then the parts by decreasing size."""
    import math

    from mislab.parallel import piece_plan

    total, block = 1000, 64
    starts = list(range(0, total, block))
    pieces, order = piece_plan(starts, block, total, workers, split_tail=True)
    assert sorted(order) == list(range(len(pieces)))
    assert [i for items, _, _ in pieces for i in range(items.start, items.stop)] == list(range(total))
    for items, number, first in pieces:
        assert items.start - first == starts[number]
    if workers == 1:
        assert [items for items, _, _ in pieces] == [slice(s, min(s + block, total)) for s in starts]
        assert order == list(range(len(starts)))
        return
    whole = len(starts) - workers
    assert all(first == 0 and items.stop - items.start == block for items, _, first in pieces[:whole])
    assert order[:whole] == list(range(whole))
    halvings = math.ceil(math.log2(4 * workers))
    for number in range(whole, len(starts)):
        size = min(block, total - starts[number])
        sizes = [items.stop - items.start for items, n, _ in pieces if n == number]
        expected = [(size >> level) - (size >> (level + 1)) for level in range(halvings)] + [size >> halvings]
        assert sizes == [part for part in expected if part > 0]
    part_sizes = [pieces[index][0].stop - pieces[index][0].start for index in order[whole:]]
    assert part_sizes == sorted(part_sizes, reverse=True)
    assert max(part_sizes[-workers:]) <= math.ceil(block / 2 ** halvings)


@pytest.mark.parametrize("workers", [1, 2])
def test_map_blocks_block_state_is_drawn_once_per_block_before_the_threads(workers):
    """block_state: called once per block, in block order, in the calling thread, on the block's generator;
    every piece of the block (split_tail parts too) gets that result in place of the generator, so the
    pieces' numbers are those drawn from the generators inside the pieces."""
    import threading

    from mislab.parallel import map_blocks

    states = []

    def block_state(generator):
        states.append(threading.current_thread().name)
        return float(torch.rand(1, generator=generator))

    def piece_from_state(rows, state, first):
        return rows.start - first, state

    def piece_from_generator(rows, generator, first):
        return rows.start - first, float(torch.rand(1, generator=generator))

    with_state = map_blocks(piece_from_state, 100, 7, torch.Generator().manual_seed(3), workers=workers,
                            split_tail=True, block_state=block_state)
    drawn = map_blocks(piece_from_generator, 100, 7, torch.Generator().manual_seed(3), workers=workers,
                       split_tail=True)
    assert with_state == drawn
    assert states == [threading.current_thread().name] * len(range(0, 100, 7))
    single = map_blocks(piece_from_state, 5, 7, torch.Generator().manual_seed(3), workers=workers,
                        split_tail=True, block_state=block_state)
    assert single == [(0, float(torch.rand(1, generator=torch.Generator().manual_seed(3))))]


def test_map_blocks_threads_take_every_block_once_in_block_order():
    """With 2 threads each thread takes the next block until none is left: every block once, results in
    block order, block b's generator the serial one's; an error reaches the caller and the other thread
    stops taking blocks."""
    import threading
    import time

    from mislab.parallel import map_blocks

    taken = []

    def block(rows, generator):
        taken.append(rows.start)
        time.sleep(0.002)
        return rows.start, threading.current_thread().name, float(torch.rand(1, generator=generator))

    results = map_blocks(block, 100, 7, torch.Generator().manual_seed(0), workers=2)
    serial = map_blocks(lambda rows, generator: (rows.start, None, float(torch.rand(1, generator=generator))),
                        100, 7, torch.Generator().manual_seed(0), workers=1)
    starts = list(range(0, 100, 7))
    assert [r[0] for r in results] == starts and sorted(taken) == starts
    assert [r[2] for r in results] == [r[2] for r in serial]
    assert len({r[1] for r in results}) == 2  # both threads took blocks (2 ms each)
    calls = []

    def failing(rows, generator):
        calls.append(rows.start)
        time.sleep(0.002)
        if rows.start == 14:
            raise KeyError(rows.start)

    with pytest.raises(KeyError):
        map_blocks(failing, 100, 7, torch.Generator(), workers=2)
    assert len(calls) < len(starts)


@pytest.fixture(scope="module")
def dining_room():
    from mislab.scenes import build_scene

    scene = build_scene({"type": "dining-room", "width": 16, "height": 12}, workers=2)
    yield scene
    scene.close()


def _learned_plane_techniques(scene):
    from mislab.techniques.learned import LearnedPlaneSampler
    from mislab.techniques.light_points import make_point_sampler
    from mislab.techniques.light_selection import LightTechnique, UniformSelection

    selection = UniformSelection(scene.lights.count)
    learned = LightTechnique(selection, LearnedPlaneSampler(scene.lights, 0.5), name="learned")   # requires grad
    spherical = LightTechnique(selection, make_point_sampler("spherical", scene.lights), name="spherical")
    return [spherical, learned]


def test_pixel_blocks_on_two_workers_keep_the_callers_no_grad(dining_room):
    """Several pixel blocks on 2 ray workers with a technique whose parameters require grad: under
    the caller's no_grad nothing requires grad (on main the block threads ran with grad enabled and
    the ray directions could not be handed to embree); identical to one worker."""
    from mislab.scenes.integrand import sample_direct_illumination

    points = dining_room.shading_points().points
    techniques = _learned_plane_techniques(dining_room)
    results = {}
    for workers in (2, 1):
        with torch.no_grad():
            f, pdf, _ = sample_direct_illumination(dining_room, points, techniques, [1, 1], 4,
                                                   torch.Generator().manual_seed(3), block_samples=256, workers=workers)
        assert not f.requires_grad and not pdf.requires_grad
        results[workers] = (f, pdf)
    assert points.count * 8 > 4 * 256          # more than 4 blocks
    assert torch.equal(results[1][0], results[2][0]) and torch.equal(results[1][1], results[2][1])


def test_pixel_blocks_with_grad_enabled_trace_rays_and_keep_the_pdf_gradient(dining_room):
    from mislab.scenes.integrand import sample_direct_illumination

    points = dining_room.shading_points().points
    techniques = _learned_plane_techniques(dining_room)
    f, pdf, _ = sample_direct_illumination(dining_room, points, techniques, [1, 1], 2,
                                           torch.Generator().manual_seed(4), block_samples=256, workers=2)
    assert pdf.requires_grad and torch.isfinite(f).all()
    pdf[..., 1].sum().backward()
    fraction = techniques[1].point_sampler.fraction
    assert fraction.grad is not None and torch.isfinite(fraction.grad).all()


def test_helper_cpu_time_counts_the_ray_tracing_processes(dining_room, monkeypatch):
    """With ray workers the torch path traces in helper processes; a CPU clock adds their time. (The
    compiled path traces in the pipeline threads themselves: its time is this process's.)"""
    from mislab.scenes.compiled import RENDER_PATH_VARIABLE
    from mislab.scenes.integrand import sample_direct_illumination
    from mislab.scenes.integrand import make_scene_techniques

    monkeypatch.setenv(RENDER_PATH_VARIABLE, "torch")

    techniques = make_scene_techniques(dining_room, [{"type": "light", "point": "spherical"}, {"type": "bsdf"}])
    points = dining_room.shading_points().points
    before = dining_room.tracer.helper_cpu_time()
    for _ in range(20):
        sample_direct_illumination(dining_room, points, techniques, [1, 1], 64, torch.Generator().manual_seed(5),
                                   block_samples=2048, workers=2)
    assert dining_room.tracer.helper_cpu_time() > before
