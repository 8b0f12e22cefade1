"""Shared pytest setup: deterministic, CPU-only, quiet."""

import os

import pytest
import torch

os.environ.setdefault("MPLBACKEND", "Agg")

# The tests' tensors are small: one intra-op thread is as fast on an idle machine and keeps
# the suite from oversubscribing a shared 2-core CI machine (measured 5-13x slower with two
# threads under load).
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
    yield
