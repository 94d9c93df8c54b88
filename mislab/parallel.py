"""Thread pools that carry torch's thread-local state into their worker threads, and block scheduling.

torch keeps grad mode (``torch.no_grad``), inference mode and the intra-op thread count per thread:
a ``ThreadPoolExecutor`` worker starts with grad ENABLED whatever its caller set, so a caller's
``torch.no_grad()`` silently stops at the pool (tensors built there from parameters then require
grad, and e.g. ``.numpy()`` fails). Every thread pool of the package goes through
:func:`map_in_threads`, which re-enters the caller's modes in each worker.

:func:`map_blocks` splits a batch (e.g. the pixels of a chunk) into blocks with one generator each
and runs them on threads; the maths functions it calls stay free of thread and seed handling.
"""

from __future__ import annotations

import itertools
import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor, wait
from typing import Any, Callable, Iterable, Sequence, TypeVar

import torch

__all__ = ["map_in_threads", "map_blocks", "block_starts", "piece_plan"]

Item = TypeVar("Item")
Result = TypeVar("Result")

_POOLS: dict[int, ThreadPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()
_IN_POOL = threading.local()


def _forget_pools_in_child() -> None:
    """A forked child has none of its parent's threads: its pools start afresh."""
    global _POOLS_LOCK
    _POOLS.clear()
    _POOLS_LOCK = threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pools_in_child)


def _mark_pool_thread() -> None:
    _IN_POOL.active = True


def _shared_pool(workers: int) -> ThreadPoolExecutor | None:
    """The process's persistent pool of ``workers`` threads (created on first use, reused by every later
    call: no thread start and exit per call -- clone, a fresh stack, torch's and numba's per-thread
    set-up, measured 2-7 ns per render sample of system time at 2 workers), or None inside one of its
    own threads (a nested call then gets a pool of its own: a saturated shared pool would deadlock)."""
    if getattr(_IN_POOL, "active", False):
        return None
    with _POOLS_LOCK:
        pool = _POOLS.get(workers)
        if pool is None:
            pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix=f"mislab-{workers}",
                                      initializer=_mark_pool_thread)
            _POOLS[workers] = pool
        return pool


def map_in_threads(function: Callable[[Item], Result], items: Iterable[Item], workers: int,
                   torch_threads: int | None = None, caller_takes_first: bool = False) -> list[Result]:
    """``[function(item) for item in items]`` computed by ``workers`` threads, results in item order.

    Each call runs under the CALLER's grad mode and inference mode, with torch intra-op threads set
    to ``torch_threads`` (default: the caller's ``torch.get_num_threads()``). ``workers == 1`` runs in
    the calling thread (no pool). The threads are the process's persistent pool of ``workers`` threads
    (reused by every call; a call from inside one of them gets fresh threads). The process-wide torch
    thread count is restored afterwards.
    caller_takes_first: the calling thread computes ``items[0]`` itself while ``workers - 1`` pool threads
        compute the others (for one item per worker that finishes its part of the work: the caller does not
        wait idle, and one thread fewer is woken; a 2-worker render's first block then starts ~0.8 ms
        sooner, measured on staircase-2).
    The first exception raised by a call is re-raised in the caller (with ``caller_takes_first``, after
    the other items' calls have returned).
    """
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    items = list(items)
    caller_threads = torch.get_num_threads()
    threads = caller_threads if torch_threads is None else torch_threads
    if not isinstance(threads, int) or threads < 1:
        raise ValueError(f"torch_threads: expected an integer >= 1, got {torch_threads!r}")
    grad_enabled = torch.is_grad_enabled()
    inference = torch.is_inference_mode_enabled()

    def call(item: Item) -> Result:
        if torch.get_num_threads() != threads:
            torch.set_num_threads(threads)
        with torch.inference_mode(inference), torch.set_grad_enabled(grad_enabled):
            return function(item)

    if workers == 1 or len(items) <= 1:
        try:
            return [call(item) for item in items]
        finally:
            if torch.get_num_threads() != caller_threads:
                torch.set_num_threads(caller_threads)
    if caller_takes_first:
        # the calling thread is in its own grad and inference mode already: no torch call before its work (a
        # torch call can hand the GIL to the woken pool thread; the first block then started ~0.3 ms later on
        # 2 workers, staircase-2, measured)
        def call_here(item: Item) -> Result:
            if caller_threads != threads:
                torch.set_num_threads(threads)
            return function(item)

        return _with_caller(call, call_here, items, workers - 1, caller_threads)
    try:
        pool = _shared_pool(workers)
        if pool is None:
            with ThreadPoolExecutor(max_workers=min(workers, len(items))) as pool:
                return list(pool.map(call, items))
        return list(pool.map(call, items))
    finally:
        # torch.set_num_threads in a worker also changes the process-wide default: restore the caller's
        torch.set_num_threads(caller_threads)


def _with_caller(call: Callable[[Item], Result], call_here: Callable[[Item], Result], items: list, pool_workers: int,
                 caller_threads: int) -> list:
    """``call_here(items[0])`` in the calling thread, ``call`` of the other items on ``pool_workers`` pool threads."""
    own_pool = None
    pool = _shared_pool(pool_workers)
    if pool is None:
        pool = own_pool = ThreadPoolExecutor(max_workers=min(pool_workers, len(items) - 1))
    try:
        futures = [pool.submit(call, item) for item in items[1:]]
        was_in_pool = getattr(_IN_POOL, "active", False)
        _IN_POOL.active = True  # a nested call from the caller's item gets fresh threads, as from a pool thread
        try:
            first = call_here(items[0])
        finally:
            _IN_POOL.active = was_in_pool
            wait(futures)  # the others share the caller's data: wait for them, even on an error
        return [first] + [future.result() for future in futures]
    finally:
        if own_pool is not None:
            own_pool.shutdown()
        torch.set_num_threads(caller_threads)


def block_starts(total: int, block: int) -> list[int]:
    """First item of every block when ``total`` items are cut into consecutive blocks of ``block``."""
    if not isinstance(block, int) or block < 1:
        raise ValueError(f"block: expected an integer >= 1, got {block!r}")
    return list(range(0, total, block))


def map_blocks(function: Callable[..., Result], total: int, block: int,
               generator: torch.Generator, workers: int = 1, torch_threads: int = 1,
               before_threads: Callable[[], None] | None = None, split_tail: bool = False,
               block_state: Callable[[torch.Generator], Any] | None = None) -> Sequence[Result]:
    """``[function(items of block b, generator of block b)]`` over the blocks of ``range(total)``.

    The items are cut into consecutive blocks of ``block`` (the last may be shorter); ``function``
    gets the block's ``slice`` and a ``torch.Generator``. With at most one block it is called once
    with ``slice(0, total)`` and ``generator`` itself. With more, one seed per block is drawn from
    ``generator`` (``torch.randint(0, 2**62, (blocks,))``, one draw) and block b uses
    ``torch.Generator().manual_seed(seed_b)``: the results depend on ``total``, ``block`` and the
    generator's state, NOT on ``workers``.

    workers: blocks computed at once by this many threads (:func:`map_in_threads`: the caller's grad
    and inference mode, torch intra-op threads ``torch_threads`` in each -- default 1: torch kernels
    release the GIL, and torch's own OpenMP threads were measured 2-20x slower on a shared 2-core
    machine); 1 computes them in the calling thread, torch settings untouched.
    before_threads: called once before the threads start (e.g. to prepare one ray-tracing helper
    per thread); not called when the blocks run in the calling thread.
    split_tail: for a ``function(items, generator, first)`` whose result on the items of a block from its
        item ``first`` on, with a NEW generator seeded as the block's, is that part of the block's result
        (the compiled render path: one random stream per point): with more than one worker the last
        ``workers`` blocks are cut into parts of 1/2, 1/4, ... of a block (:func:`piece_plan`), so that the
        threads finish together: they take the whole blocks in order, then the parts, largest first. Results
        then one per piece, in item order; the numbers do not depend on ``workers`` either way. Without it
        ``function(items, generator)``.
    block_state: ``block_state(generator of block b)`` is called for every block here, in block order and in
        the calling thread, and ``function`` gets its result in place of the generator (the parts of a split
        block share it): what a block draws from its generator, drawn before the threads start (the compiled
        render path's kernel seeds: a torch call per block in the threads cost ~60 us of CPU each, with the
        caches cold after a kernel call, measured).
    Results in block order.
    """
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    starts = block_starts(total, block)
    if len(starts) <= 1:
        source = generator if block_state is None else block_state(generator)
        return [function(slice(0, total), source, 0) if split_tail else function(slice(0, total), source)]
    seeds = torch.randint(0, 2**62, (len(starts),), generator=generator).tolist()
    states = None if block_state is None else [block_state(torch.Generator().manual_seed(seed)) for seed in seeds]
    workers = min(workers, len(starts))
    pieces, order = piece_plan(starts, block, total, workers, split_tail)

    def run(index: int) -> Result:
        items, number, first = pieces[index]
        source = torch.Generator().manual_seed(seeds[number]) if states is None else states[number]
        return function(items, source, first) if split_tail else function(items, source)

    if workers == 1:
        return [run(index) for index in range(len(pieces))]
    if before_threads is not None:
        before_threads()
    # each thread takes the next block until none is left: one task per thread, not one per block (a task
    # per block cost the calling thread a wake-up and its futures per block, ~30 us each, measured)
    results: list = [None] * len(pieces)
    next_block = itertools.count()  # next() is atomic under the GIL
    failed = threading.Event()

    def take_blocks(_: int) -> None:
        while not failed.is_set():
            taken = next(next_block)
            if taken >= len(pieces):
                return
            number = order[taken]
            try:
                results[number] = run(number)
            except BaseException:
                failed.set()  # the other threads stop after their current block
                raise

    # the calling thread takes blocks too: the first block starts without waking a thread
    map_in_threads(take_blocks, range(workers), workers, torch_threads=torch_threads, caller_takes_first=True)
    return results


def piece_plan(starts: Sequence[int], block: int, total: int, workers: int,
               split_tail: bool) -> tuple[list[tuple[slice, int, int]], list[int]]:
    """The work of :func:`map_blocks`: ``(pieces, order)``.

    pieces: ``(items, block number, first)`` in item order, ``first`` the piece's first item's place in its
        block (0 for a whole block). With ``split_tail`` and ``workers > 1`` the last ``workers`` blocks are
        cut into parts of 1/2, 1/4, ..., 1/2^h, 1/2^h of a block, h = ceil(log2(4 workers)) (integer cuts;
        empty parts dropped); otherwise every piece is a whole block.
    order: the order in which the threads take the pieces: the whole blocks in order, then the parts, largest
        first (ties in item order). The threads' last pieces are then at most ~1/(4 workers) of a block, so
        they finish within about that of each other: cutting the last blocks in ``workers`` equal parts left
        1.05-1.25 ms between the two threads' ends (median, 2 workers, staircase-2 at 16384 pixels, ~40 ms
        renders) and this cut 0.3-0.4 ms, for 4 more kernel calls of ~0.1 ms each.
    """
    pieces = [(slice(start, min(start + block, total)), number, 0) for number, start in enumerate(starts)]
    if not split_tail or workers <= 1:
        return pieces, list(range(len(pieces)))
    tail = pieces[-workers:]
    del pieces[-workers:]
    whole = len(pieces)
    halvings = math.ceil(math.log2(4 * workers))
    for items, number, _ in tail:  # (integer cuts: numpy's linspace cost ~70 us per block here, cold)
        size = items.stop - items.start
        cuts = sorted({items.start + size - (size >> level) for level in range(halvings + 1)} | {items.stop})
        pieces.extend((slice(a, b), number, a - items.start) for a, b in zip(cuts[:-1], cuts[1:]) if b > a)
    parts = sorted(range(whole, len(pieces)), key=lambda index: (pieces[index][0].start - pieces[index][0].stop, index))
    return pieces, list(range(whole)) + parts
