"""Thread pools that carry torch's thread-local state into their worker threads.

torch keeps grad mode (``torch.no_grad``), inference mode and the intra-op thread count per thread:
a ``ThreadPoolExecutor`` worker starts with grad ENABLED whatever its caller set, so a caller's
``torch.no_grad()`` silently stops at the pool (tensors built there from parameters then require
grad, and e.g. ``.numpy()`` fails). Every thread pool of the package goes through
:func:`map_in_threads`, which re-enters the caller's modes in each worker.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Iterable, TypeVar

import torch

__all__ = ["map_in_threads"]

Item = TypeVar("Item")
Result = TypeVar("Result")


def map_in_threads(function: Callable[[Item], Result], items: Iterable[Item], workers: int,
                   torch_threads: int | None = None) -> list[Result]:
    """``[function(item) for item in items]`` computed by ``workers`` threads, results in item order.

    Each call runs under the CALLER's grad mode and inference mode, with torch intra-op threads set
    to ``torch_threads`` (default: the caller's ``torch.get_num_threads()``). ``workers == 1`` runs in
    the calling thread (no pool). The process-wide torch thread count is restored afterwards.
    The first exception raised by a call is re-raised in the caller.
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
    try:
        with ThreadPoolExecutor(max_workers=min(workers, len(items))) as pool:
            return list(pool.map(call, items))
    finally:
        # torch.set_num_threads in a worker also changes the process-wide default: restore the caller's
        torch.set_num_threads(caller_threads)
