"""Read ahead on a second thread, so chunk I/O and decompression (which release the GIL)
overlap with image decoding and descriptor work on the consumer's thread."""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterator
from typing import TypeVar

T = TypeVar("T")

_DONE = object()


def prefetch(it: Iterator[T], depth: int = 64) -> Iterator[T]:
    """Items of ``it`` in order, produced up to ``depth`` ahead by a worker thread.

    Exceptions raised by ``it`` are re-raised in the consumer at the point they occurred.
    When the consumer stops early (break, error, garbage collection), the worker is told to
    stop and ``it`` is closed on the worker's thread.
    """
    q: queue.Queue[object] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item: object) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for item in it:
                if not put(item):
                    break
            else:
                put(_DONE)
        except BaseException as err:  # handed to the consumer, which re-raises it
            put(err)
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                close()

    worker = threading.Thread(target=work, name="logloc-prefetch", daemon=True)
    worker.start()
    try:
        while True:
            item = q.get()
            if item is _DONE:
                return
            if isinstance(item, BaseException):
                raise item
            yield item  # type: ignore[misc]
    finally:
        stop.set()
        worker.join(timeout=5.0)
