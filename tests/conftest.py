"""Fixtures shared by several test modules (pytest finds them here; no test imports another)."""
from __future__ import annotations

import pytest

from tests.helpers import FINETUNE_TINY, finetune_inputs


@pytest.fixture
def one_torch_thread():
    """As finetune runs (finetune.threads): small networks, and no oversubscribed cores."""
    import torch
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def finetune_models(tmp_path_factory):
    """(softgpt.pt, skel.pt, goals folder) at tiny sizes, for FINETUNE_TINY."""
    return finetune_inputs(tmp_path_factory.mktemp("finetune_models"), FINETUNE_TINY)


def pytest_runtest_logreport(report):
    """With SOFTGPT_TEST_TIMES=FILE, each test phase's seconds are appended to FILE as it ends
    ("seconds phase outcome nodeid"), so a run that is stopped early still says where the time went
    (``sort -rn FILE | head``); CI's time budget is kept with it."""
    import os
    path = os.environ.get("SOFTGPT_TEST_TIMES")
    if path:
        with open(path, "a") as f:
            f.write(f"{report.duration:.2f} {report.when} {report.outcome} {report.nodeid}\n")
