import os

# Keep hypothesis fast and deterministic on 2-core CI.
from hypothesis import settings

settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


if os.environ.get("PYTEST_XDIST_WORKER"):
    # two workers on two cores: one torch thread each (two spin-waiting threads per worker on a busy CPU make
    # small kernels 9x slower, bench/instants.py)
    import torch

    torch.set_num_threads(1)
