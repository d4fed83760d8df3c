"""Shared set-up for the model tests: a fixed torch seed, and one intra-op thread.

One thread because the CI VM's 2 cores are shared: two OpenMP threads on an oversubscribed VM ran the tiny
tokenizers' steps about 5x slower than one (measured: IMU step 254 ms vs 50 ms at load 5).
"""

from collections.abc import Iterator

import pytest
import torch


@pytest.fixture(autouse=True)
def _seeded_single_thread() -> Iterator[None]:
    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
