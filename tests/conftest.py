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


@pytest.fixture(scope="session", autouse=True)
def private_cache_folder(tmp_path_factory):
    """Every test (and every subprocess it starts) caches references under a temporary folder,
    never in the user's ``~/.cache/mislab``: ``MISLAB_CACHE_DIR`` points there for the session."""
    folder = tmp_path_factory.mktemp("mislab-cache")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MISLAB_CACHE_DIR", str(folder))
        yield folder


@pytest.fixture(scope="module")
def dask_client():
    """A real Dask ``LocalCluster`` of 2 worker processes on 127.0.0.1 (mislab's) and its client."""
    distributed = pytest.importorskip("distributed")
    from mislab.sweep.engines import local_cluster

    cluster = local_cluster(2)
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()
