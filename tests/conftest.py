import os

# Dr.Jit kernel cache in a writable place (CI runs on a clean clone).
os.environ.setdefault("DRJIT_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".drjit-cache"))
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


import pytest


@pytest.fixture
def one_torch_thread():
    """One torch thread for the test: much faster than two on a shared 2-core machine; restored after."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
