import pytest
import torch as th


@pytest.fixture(autouse=True, scope="session")
def _one_thread():
    # One thread per pytest-xdist worker: the formula tests compare small tensors, quick and deterministic on 2 cores,
    # and two workers of 2 threads each on 2 cores would contend. Session-wide, so that it holds in module and session
    # fixtures too (they are set up before any function's fixture).
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)
