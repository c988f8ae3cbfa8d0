"""Small torch work on one thread.

torch's intra-op thread pool pays off on large tensors; the hand model's posing and the
pianist's solver run many small batched operations, and on a busy two-core machine their threads
wait on each other: a 32-frame chunk of hand meshes took 230 ms with two threads and 6-14 ms
with one.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch


@contextmanager
def one_torch_thread() -> Iterator[None]:
    """Run the block with torch on one thread, then restore the thread count it had."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
