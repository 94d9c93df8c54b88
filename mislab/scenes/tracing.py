"""Ray queries against a triangle soup with embreex, chunked and spread over processes.

``embreex.rtcore_scene.EmbreeScene.run`` loops over rays serially and holds the GIL for the
whole call, so a thread pool does not scale (measured: 5.07 M vs 5.13 M occlusion rays/s with
1 and 2 threads on the same rays). :class:`RayTracer` therefore parallelises over
*processes*: with ``workers = W`` the calling process traces one share of the chunks itself
and ``W - 1`` helper processes (started once, each holding its own copy of the BVH) trace the
rest; rays and results travel through per-helper shared-memory buffers, so nothing is pickled
per call. Memory is bounded by ``chunk_rays`` per buffer, independent of the batch size.

Concurrent callers: :meth:`RayTracer.concurrent` (called by the direct-illumination assembly when it
runs its pixel blocks on ``workers`` threads) starts ``workers`` helpers; from then on a query of at
most ``chunk_rays`` rays borrows ONE helper for its whole batch, so each pipeline thread traces on its
own process while the others run torch code (embree in the calling process would hold the GIL).
Larger queries keep the round-robin over the caller and the helpers.

All queries take float32 numpy arrays (embree is single precision): ``origins``/``directions``
``[R, 3]``; ``directions`` need not be unit length for ``first_hit`` (the distance is then in
units of the direction's length), but they are unit in all mislab callers.
"""

from __future__ import annotations

import queue
import select
import subprocess
import sys
import threading
import weakref
from multiprocessing import shared_memory

import numpy as np

__all__ = ["RayTracer", "MISS"]

MISS = -1
"""Primitive index reported for a ray that hits nothing."""

_QUERIES = ("first_hit", "hit_distance", "occluded")
_MIN_SPLIT = 4096  # batches below 2 * _MIN_SPLIT rays are traced by the caller alone
try:
    import os as _os

    _CLOCK_TICKS = float(_os.sysconf("SC_CLK_TCK"))
except (AttributeError, ValueError, OSError):  # pragma: no cover - not POSIX
    _CLOCK_TICKS = 100.0


def _build_embree(triangles: np.ndarray):
    from embreex.mesh_construction import TriangleMesh
    from embreex.rtcore_scene import EmbreeScene

    scene = EmbreeScene()
    TriangleMesh(scene, np.ascontiguousarray(triangles, dtype=np.float32))
    return scene


def _run_query(scene, query: str, origins: np.ndarray, directions: np.ndarray,
               max_distance: np.ndarray | None, out_index: np.ndarray, out_distance: np.ndarray) -> None:
    """Trace one chunk; writes primitive index (or occluded flag) into ``out_index`` and, for
    ``hit_distance``, the distance into ``out_distance``."""
    if query == "first_hit":
        out_index[:] = scene.run(origins, directions, query="INTERSECT")
    elif query == "hit_distance":
        result = scene.run(origins, directions, output=1)
        out_index[:] = result["primID"]
        out_distance[:] = result["tfar"]
    elif query == "occluded":
        # embreex returns a geometry id (>= 0) for an occluded ray and -1 otherwise.
        out_index[:] = scene.run(origins, directions, dists=max_distance, query="OCCLUDED") >= 0
    else:  # pragma: no cover - guarded by RayTracer
        raise ValueError(f"query: unknown {query!r}")


class _Helper:
    """One helper process (``python -m mislab.scenes._ray_worker``) with its shared-memory buffers.

    A subprocess rather than ``multiprocessing.Process``: it needs no ``if __name__ == "__main__"``
    guard in the caller's script and does not import torch."""

    def __init__(self, triangles: np.ndarray, chunk_rays: int) -> None:
        self.triangles_memory = shared_memory.SharedMemory(create=True, size=triangles.nbytes)
        np.ndarray(triangles.shape, dtype=np.float32, buffer=self.triangles_memory.buf)[:] = triangles
        self.input_memory = shared_memory.SharedMemory(create=True, size=chunk_rays * 7 * 4)
        self.output_memory = shared_memory.SharedMemory(create=True, size=chunk_rays * 8)
        self.rays = np.ndarray((chunk_rays, 7), dtype=np.float32, buffer=self.input_memory.buf)
        self.out_index = np.ndarray((chunk_rays,), dtype=np.int32, buffer=self.output_memory.buf)
        self.out_distance = np.ndarray((chunk_rays,), dtype=np.float32, buffer=self.output_memory.buf,
                                       offset=4 * chunk_rays)
        self.process = subprocess.Popen(
            [sys.executable, "-m", "mislab.scenes._ray_worker", self.triangles_memory.name,
             str(triangles.shape[0]), self.input_memory.name, self.output_memory.name, str(chunk_rays)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
        )
        if self.process.stdout.readline().strip() != b"ready":
            self.close()
            raise RuntimeError("ray worker process failed to start")

    def send(self, query: str, count: int) -> None:
        self.process.stdin.write(f"{query} {count}\n".encode())
        self.process.stdin.flush()

    def receive(self) -> int:
        line = self.process.stdout.readline()
        if not line:
            raise RuntimeError("ray worker process died")
        return int(line)

    def close(self) -> None:
        try:
            if self.process.poll() is None:
                self.process.stdin.write(b"\n")
                self.process.stdin.flush()
                self.process.wait(timeout=5)
        except (BrokenPipeError, OSError, subprocess.TimeoutExpired):  # pragma: no cover
            self.process.kill()
        for stream in (self.process.stdin, self.process.stdout):
            try:
                stream.close()
            except OSError:  # pragma: no cover
                pass
        del self.rays, self.out_index, self.out_distance
        for memory in (self.triangles_memory, self.input_memory, self.output_memory):
            memory.close()
            memory.unlink()


def _readable(helper: "_Helper") -> bool:
    return bool(select.select([helper.process.stdout], [], [], 0)[0])


def _close_helpers(helpers: list[_Helper]) -> None:
    for helper in helpers:
        helper.close()
    helpers.clear()


class RayTracer:
    """Closest-hit and occlusion queries on ``triangles`` [T, 3, 3] (world space, float32).

    workers: processes tracing at once (1 = only the caller; W > 1 starts W - 1 helpers lazily
      on the first query that has more than one chunk). chunk_rays: rays per chunk / buffer.
    Results are identical for any ``workers`` (each ray is traced by the same embree code).
    """

    def __init__(self, triangles: np.ndarray, workers: int = 1, chunk_rays: int = 1 << 17) -> None:
        triangles = np.ascontiguousarray(triangles, dtype=np.float32)
        if triangles.ndim != 3 or triangles.shape[1:] != (3, 3) or triangles.shape[0] == 0:
            raise ValueError(f"triangles: expected shape [T>0, 3, 3], got {tuple(triangles.shape)}")
        if not np.isfinite(triangles).all():
            raise ValueError("triangles: contains non-finite coordinates")
        if not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
        if not isinstance(chunk_rays, int) or chunk_rays < 1:
            raise ValueError(f"chunk_rays: expected an integer >= 1, got {chunk_rays!r}")
        self.triangles = triangles
        self.workers = workers
        self.chunk_rays = chunk_rays
        self._scene = _build_embree(triangles)
        self._helpers: list[_Helper] = []
        self._finalizer = weakref.finalize(self, _close_helpers, self._helpers)
        # Concurrent callers (the integrand's pipeline threads): each single-chunk query borrows one
        # helper "lane" from this pool; whole-pool round-robin queries hold _round_robin.
        self._lanes: queue.LifoQueue = queue.LifoQueue()
        self._lane_count = 0
        self._lock = threading.Lock()
        self._round_robin = threading.Lock()

    # -- lifecycle -------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the helper processes (they are also stopped at garbage collection / exit)."""
        _close_helpers(self._helpers)

    def set_workers(self, workers: int) -> None:
        """Change the number of tracing processes. Helpers already started stay alive but idle (a
        later increase reuses them instead of paying the process start and BVH build again); ``close``
        stops them. Ends :meth:`concurrent` mode. Not to be called while other threads are tracing."""
        if not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
        with self._lock:
            self._lanes = queue.LifoQueue()
            self._lane_count = 0
            self.workers = workers

    def _ensure_helpers(self, count: int | None = None) -> None:
        with self._lock:
            count = self.workers - 1 if count is None else count
            while len(self._helpers) < count:
                self._helpers.append(_Helper(self.triangles, self.chunk_rays))

    def _ensure_lanes(self) -> None:
        """One helper process per worker for concurrent callers (W helpers, so no caller thread holds
        the GIL inside embree while the other runs torch code)."""
        if self._lane_count >= self.workers:
            return
        self._ensure_helpers(self.workers)
        with self._lock:
            while self._lane_count < self.workers:
                self._lanes.put(self._helpers[self._lane_count])
                self._lane_count += 1

    def concurrent(self) -> "RayTracer":
        """Prepare for queries from up to ``workers`` threads at once (starts ``workers`` helpers).

        After this, a query of at most ``chunk_rays`` rays borrows one helper for its whole batch
        (the waiting thread releases the GIL), so ``workers`` threads trace at once; larger queries
        still use the round-robin over the caller and the helpers. Returns self."""
        if self.workers > 1:
            self._ensure_lanes()
        return self

    def helper_cpu_time(self) -> float:
        """CPU seconds (user + system) used so far by the running helper processes (0 with workers = 1).

        Read from ``/proc/<pid>/stat`` (Linux; elsewhere 0.0), resolution one clock tick (10 ms):
        a CPU clock adds this to ``time.process_time()`` so ray tracing in helpers is counted."""
        ticks = 0
        for helper in list(self._helpers):
            try:
                with open(f"/proc/{helper.process.pid}/stat", "rb") as handle:
                    fields = handle.read().rsplit(b")", 1)[1].split()
                ticks += int(fields[11]) + int(fields[12])  # utime, stime (fields 14, 15 of proc(5))
            except (OSError, IndexError, ValueError):
                continue
        return ticks / _CLOCK_TICKS

    # -- queries ---------------------------------------------------------------------------
    def first_hit(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """[R] int32 index of the first triangle hit along each ray (MISS = -1 for none)."""
        index, _ = self._dispatch("first_hit", origins, directions, None)
        return index

    def hit_distance(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """([R] int32 first triangle index or MISS, [R] float32 ray parameter t of the hit; huge if MISS)."""
        return self._dispatch("hit_distance", origins, directions, None)

    def occluded(self, origins: np.ndarray, directions: np.ndarray, max_distance: np.ndarray) -> np.ndarray:
        """[R] bool: does any triangle cross the ray segment (0, max_distance) (t in direction units)?"""
        index, _ = self._dispatch("occluded", origins, directions, max_distance)
        return index.astype(bool)

    def _dispatch(self, query: str, origins, directions, max_distance):
        origins = np.ascontiguousarray(origins, dtype=np.float32)
        directions = np.ascontiguousarray(directions, dtype=np.float32)
        if origins.ndim != 2 or origins.shape[1] != 3:
            raise ValueError(f"origins: expected shape [R, 3], got {tuple(origins.shape)}")
        if directions.shape != origins.shape:
            raise ValueError(f"directions: expected shape {tuple(origins.shape)}, got {tuple(directions.shape)}")
        count = origins.shape[0]
        if max_distance is not None:
            max_distance = np.ascontiguousarray(max_distance, dtype=np.float32).reshape(-1)
            if max_distance.shape[0] != count:
                raise ValueError(f"max_distance: expected {count} values, got {max_distance.shape[0]}")
        out_index = np.empty(count, dtype=np.int32)
        out_distance = np.empty(count, dtype=np.float32) if query == "hit_distance" else np.empty(0, np.float32)
        if count == 0:
            return out_index, out_distance
        chunk = self.chunk_rays
        if self._lane_count and count <= chunk:
            return self._trace_on_lane(query, origins, directions, max_distance, out_index, out_distance)
        with self._round_robin:
            return self._round_robin_dispatch(query, origins, directions, max_distance, out_index, out_distance)

    def _trace_on_lane(self, query, origins, directions, max_distance, out_index, out_distance):
        """Whole (single-chunk) batch on one borrowed helper process (see :meth:`concurrent`)."""
        helper = self._lanes.get()
        try:
            n = origins.shape[0]
            helper.rays[:n, 0:3] = origins
            helper.rays[:n, 3:6] = directions
            if max_distance is not None:
                helper.rays[:n, 6] = max_distance
            helper.send(query, n)
            helper.receive()
            out_index[:] = helper.out_index[:n]
            if query == "hit_distance":
                out_distance[:] = helper.out_distance[:n]
        finally:
            self._lanes.put(helper)
        return out_index, out_distance

    def _round_robin_dispatch(self, query, origins, directions, max_distance, out_index, out_distance):
        count = origins.shape[0]
        chunk = self.chunk_rays
        if self.workers > 1 and count >= 2 * _MIN_SPLIT:
            # Split so every worker gets a share (a batch smaller than chunk_rays would run serially).
            chunk = min(chunk, max(_MIN_SPLIT, -(-count // self.workers)))
        starts = list(range(0, count, chunk))
        if self.workers > 1 and len(starts) > 1:
            self._ensure_helpers()
        borrowed: list[_Helper] = []
        if len(starts) > 1 and self._lane_count:  # helpers are shared with concurrent callers: borrow them
            borrowed = [self._lanes.get() for _ in range(self.workers - 1)]
            helpers = borrowed
        else:
            helpers = self._helpers[: self.workers - 1] if len(starts) > 1 else []
        try:
            self._round_robin_chunks(query, origins, directions, max_distance, out_index, out_distance,
                                     chunk, starts, helpers)
        finally:
            for helper in borrowed:
                self._lanes.put(helper)
        return out_index, out_distance

    def _round_robin_chunks(self, query, origins, directions, max_distance, out_index, out_distance,
                            chunk, starts, helpers):
        count = origins.shape[0]

        def slot(start):
            return slice(start, min(start + chunk, count))

        def local(start):
            part = slot(start)
            _run_query(self._scene, query, origins[part], directions[part],
                       None if max_distance is None else max_distance[part], out_index[part],
                       out_distance[part] if query == "hit_distance" else out_distance)

        # Round-robin: helpers get a chunk each, the caller traces one, then collect and refill.
        pending: dict[int, int] = {}
        waiting = list(starts)
        while waiting or pending:
            for helper_number, helper in enumerate(helpers):
                if helper_number not in pending and waiting:
                    start = waiting.pop()
                    part = slot(start)
                    n = part.stop - part.start
                    helper.rays[:n, 0:3] = origins[part]
                    helper.rays[:n, 3:6] = directions[part]
                    if max_distance is not None:
                        helper.rays[:n, 6] = max_distance[part]
                    helper.send(query, n)
                    pending[helper_number] = start
            if waiting:
                local(waiting.pop())
            for helper_number in list(pending):
                helper = helpers[helper_number]
                if waiting and not _readable(helper):
                    continue
                n = helper.receive()
                part = slot(pending.pop(helper_number))
                out_index[part] = helper.out_index[:n]
                if query == "hit_distance":
                    out_distance[part] = helper.out_distance[:n]

    def __getstate__(self):
        raise TypeError("RayTracer holds an embree scene and worker processes; it cannot be pickled")
