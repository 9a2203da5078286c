"""BLAS thread limits for code that makes many small matrix products (DenseVLAD's)."""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator

from threadpoolctl import ThreadpoolController


@functools.cache
def _controller() -> ThreadpoolController:
    # Built on first use, when numpy's BLAS is loaded; inspecting the libraries costs ~2 ms.
    return ThreadpoolController()


@contextlib.contextmanager
def blas_threads(limit: int) -> Iterator[None]:
    """At most ``limit`` BLAS threads inside the block, the previous numbers restored after.

    DenseVLAD makes about a hundred small products per image. OpenBLAS hands each to its
    worker threads, which spin between calls: with two threads on a loaded two-core
    machine (or fleet workers side by side) a retrieval-only localize spent 135 ms of CPU
    per image instead of 16 ms with one thread, and the wall clock fell 7x. One thread
    per describe call is the right size for these products; parallelism belongs to the
    caller (fleet jobs, read-ahead).
    """
    with _controller().limit(limits=limit, user_api="blas"):
        yield
