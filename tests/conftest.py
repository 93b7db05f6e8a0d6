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

#: Files that take minutes, run first: under ``--dist loadfile`` a long file handed out last keeps one worker busy
#: after the other has finished (the paper profile's end to end, about 3 of the suite's minutes).
FIRST = ("tests/experiments/test_paper_profile.py",)


def pytest_collection_modifyitems(config, items):
    # a stable sort: the rest keep their order
    items.sort(key=lambda item: not any(item.nodeid.startswith(f) for f in FIRST))
