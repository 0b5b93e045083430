"""Fixtures shared by the project's own tests (plugin authors get theirs from robot_runtime.testing)."""

import pytest
import torch


@pytest.fixture
def one_torch_thread():
    """Tiny networks: one intra-op thread is fastest, and on a shared machine several threads spin against each other."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
