"""How many threads torch may use: one per process unless the caller asks for more.

The networks here are small (two layers of 64): intra-op threads buy nothing, and when
another job shares the machine, oversubscribed OpenMP threads spin and a run slows down
several times (``benchmarks/threads_under_load.py``). Every entry point that trains or
evaluates (``pg.train``, ``pg.evaluate``, sweeps, the pipeline, the figure scripts) runs
inside ``torch_threads`` and restores the previous count afterwards.
"""

from __future__ import annotations

from contextlib import contextmanager

DEFAULT_THREADS = 1


def check_threads(threads) -> int | None:
    """``threads``: a positive int, or None to leave torch's setting as it is;
    ``ValueError`` for anything else."""
    if threads is None:
        return None
    if isinstance(threads, bool) or not float(threads).is_integer() or int(threads) < 1:
        raise ValueError(f"threads must be a positive integer or None, got {threads}")
    return int(threads)


@contextmanager
def torch_threads(threads: int | None = DEFAULT_THREADS):
    """Run the block with ``threads`` intra-op torch threads (None: unchanged), restoring
    the caller's count afterwards; ``ValueError`` as ``check_threads``."""
    import torch  # here, so that the command line's parsers need no torch

    threads = check_threads(threads)
    before = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)
