"""Shared fixtures."""

import pytest
import torch


@pytest.fixture(scope="module")
def one_thread():
    """Runs a test module on one torch thread.

    These tests use small batched kernels. Intra-op threads only add overhead, and when the cores are shared with
    other jobs two spinning OpenMP threads make the element-wise kernels about 15× slower.
    """
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
