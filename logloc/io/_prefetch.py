"""Read ahead on a second thread, so chunk I/O and decompression (which release the GIL)
overlap with image decoding and descriptor work on the consumer's thread; and images decoded
on that thread too, where cv2 runs without the GIL."""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterator
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from logloc.errors import LogReadError
from logloc.io import images
from logloc.io.base import RawMessage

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


# Read-ahead depth in messages: raw ones are small (compressed payloads); decoded images
# of up to MAX_IMAGE_PIXELS are not, so fewer of them wait.
RAW_AHEAD = 64
DECODED_AHEAD = 8
Decoded = NDArray[np.uint8] | LogReadError | None


def decoding_ahead(stream: Iterator[RawMessage], image_topics: set[str], start_ns: int | None,
                   end_ns: int | None) -> Iterator[tuple[RawMessage, Decoded]]:
    """Each message with its decoded image (or the error decoding gave; None for messages
    of other topics or outside [start_ns, end_ns)): the same calls ``accept`` makes."""

    for raw in stream:
        now = raw.log_time_ns
        if raw.topic not in image_topics or (start_ns is not None and now < start_ns) \
                or (end_ns is not None and now >= end_ns):
            yield raw, None
            continue
        try:
            yield raw, images.decode_image(raw.canonical_type, raw.decoded)  # by module: patchable in tests
        except LogReadError as err:
            yield raw, err
