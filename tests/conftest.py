import pytest
import torch as th


@pytest.fixture(autouse=True)
def _one_thread():
    # The formula tests compare small tensors; one thread keeps them quick and deterministic on 2 cores.
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)
