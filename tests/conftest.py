import os

import torch as th


def pytest_configure(config):
    # With pytest-xdist, each worker is one process: one torch thread each avoids oversubscribing the cores
    # (2 workers x 2 intra-op threads on a 2-core machine slows the learning test several-fold).
    if os.environ.get("PYTEST_XDIST_WORKER"):
        th.set_num_threads(1)
