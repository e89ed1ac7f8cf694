import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    """The networks are small: one torch thread is fastest and fair to a shared CPU."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)
