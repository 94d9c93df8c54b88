"""Helper process for :class:`mislab.scenes.tracing.RayTracer` (numpy + embreex only; no torch).

Started as ``python -m mislab.scenes._ray_worker TRIANGLES_SHM T INPUT_SHM OUTPUT_SHM CHUNK``. Reads
one request a line from stdin (``QUERY COUNT``), traces the rays in the input buffer, writes the
results to the output buffer and answers ``COUNT`` on stdout; an empty line / EOF ends it.
"""

from __future__ import annotations

import sys
from multiprocessing import resource_tracker, shared_memory

import numpy as np


def _attach(name: str) -> shared_memory.SharedMemory:
    memory = shared_memory.SharedMemory(name=name)
    # The parent owns (and unlinks) the block; stop this process's tracker from unlinking it too.
    try:
        resource_tracker.unregister(memory._name, "shared_memory")  # noqa: SLF001
    except Exception:  # pragma: no cover
        pass
    return memory


def main(argv: list[str]) -> None:
    from mislab.scenes.tracing import _build_embree, _run_query

    triangles_name, triangle_count, input_name, output_name, chunk_text = argv
    triangle_count, chunk_rays = int(triangle_count), int(chunk_text)
    triangles_memory = _attach(triangles_name)
    triangles = np.ndarray((triangle_count, 3, 3), dtype=np.float32, buffer=triangles_memory.buf).copy()
    scene = _build_embree(triangles)
    input_memory, output_memory = _attach(input_name), _attach(output_name)
    rays = np.ndarray((chunk_rays, 7), dtype=np.float32, buffer=input_memory.buf)
    out_index = np.ndarray((chunk_rays,), dtype=np.int32, buffer=output_memory.buf)
    out_distance = np.ndarray((chunk_rays,), dtype=np.float32, buffer=output_memory.buf, offset=4 * chunk_rays)
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    stdout.write(b"ready\n")
    stdout.flush()
    for line in stdin:
        words = line.split()
        if not words:
            break
        query, count = words[0].decode(), int(words[1])
        _run_query(scene, query, rays[:count, 0:3], rays[:count, 3:6],
                   rays[:count, 6] if query == "occluded" else None, out_index[:count], out_distance[:count])
        stdout.write(b"%d\n" % count)
        stdout.flush()


if __name__ == "__main__":
    main(sys.argv[1:])
