"""torch on one thread for a block, and its thread count back after, even on an error."""

from __future__ import annotations

import pytest
import torch

from pipeline.core.torch_threads import one_torch_thread


def test_one_thread_inside_and_the_count_restored_after():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with one_torch_thread():
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 2
        with pytest.raises(RuntimeError), one_torch_thread():
            raise RuntimeError("inside")
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
