"""Shared pytest fixtures."""

import pytest
import torch


@pytest.fixture(scope="module")
def single_torch_thread():
    """Small tensors: one intra-op thread avoids oversubscription on a shared 2-core machine.

    Use with ``pytestmark = pytest.mark.usefixtures("single_torch_thread")``."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
