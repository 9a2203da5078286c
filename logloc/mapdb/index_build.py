"""Building a map's stored index while the map is written: descriptors spilled to scratch,
then per camera an IVF-PQ index trained (or, when the map grows, the old one extended) and
the index file written beside the map (logloc.mapdb.index)."""

from __future__ import annotations

import logging
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from numpy.typing import NDArray

from logloc.mapdb.index import (
    INDEX_IVFPQ,
    INDEX_NONE,
    CameraIndex,
    CameraRows,
    IndexParams,
    MapIndex,
    add_rows,
    add_with_ids,
    faiss_or_none,
    index_file_name,
    renumber,
    train_ivfpq,
    training_sample,
    wants_index,
    write_index_file,
)

log = logging.getLogger(__name__)


class IndexBuilder:
    """Fed a map's descriptors and pose stamps as they are written, writes its index file.

    A camera's rows are those of the loaded map (logloc.mapdb.load_map): stamps with both a
    descriptor and a map pose, sorted, the last descriptor of a stamp kept. With ``base`` (the
    index of the map being grown) a camera's trained quantizer and its codes are kept and only
    the rows the base lacks are encoded: no retraining, so the old rows' candidates do not move.
    """

    def __init__(self, scratch: Path, metric: str, dim: int, kind: str, base: MapIndex | None = None) -> None:
        self.scratch = scratch
        self.metric = metric
        self.dim = dim
        self.kind = kind
        self.base = base
        self._files: dict[str, BinaryIO] = {}
        self._count: dict[str, int] = defaultdict(int)
        self._row_of: dict[str, dict[int, int]] = defaultdict(dict)
        self._posed: dict[str, set[int]] = defaultdict(set)

    def add_descriptor(self, namespace: str, stamp_ns: int, vector: NDArray[np.float32]) -> None:
        f = self._files.get(namespace)
        if f is None:
            self.scratch.mkdir(parents=True, exist_ok=True)
            f = self._files[namespace] = (self.scratch / f"index-{len(self._files)}.f32").open("wb")
        f.write(np.ascontiguousarray(vector, np.float32).tobytes())
        self._row_of[namespace][stamp_ns] = self._count[namespace]
        self._count[namespace] += 1

    def add_pose(self, namespace: str, stamp_ns: int) -> None:
        self._posed[namespace].add(stamp_ns)

    def finish(self, map_path: Path, build_id: str) -> dict[str, Any] | None:
        """Write ``<map name>.<build_id>.index`` beside ``map_path``; returns the map metadata's
        ``index`` entry, or None when no camera wants an index."""
        cams: list[CameraRows] = []
        rows_of: dict[str, int] = {}
        spills: list[Any] = []
        try:
            for ns in sorted(self._files):
                self._files[ns].close()
                by_stamp = self._row_of[ns]
                stamps = np.array(sorted(s for s in by_stamp if s in self._posed[ns]), np.int64)
                kept = self.base is not None and ns in self.base.cameras and self.kind != INDEX_NONE
                if stamps.size == 0 or not (kept or wants_index(self.kind, int(stamps.size))):
                    continue
                if faiss_or_none() is None:
                    log.warning("%s: %s: no stored index (faiss-cpu is not installed)", map_path, ns)
                    continue
                spill = np.memmap(self.scratch / f"index-{sorted(self._files).index(ns)}.f32", np.float32, "r",
                                  shape=(self._count[ns], self.dim))
                spills.append(spill)
                src = np.array([by_stamp[int(s)] for s in stamps], np.int64)
                index, params = self._camera_index(map_path, ns, stamps, spill, src)
                cams.append(CameraRows(ns, stamps, _blocks(spill, src), index, params, self.dim))
                rows_of[ns] = int(stamps.size)
            if not cams:
                return None
            name = index_file_name(map_path.name, build_id)
            write_index_file(map_path.parent / name, build_id, self.metric, cams)
            return {"file": name, "build_id": build_id, "kind": INDEX_IVFPQ, "cameras": rows_of}
        finally:
            for f in self._files.values():
                f.close()
            del spills

    def _camera_index(self, map_path: Path, ns: str, stamps: NDArray[np.int64], spill: NDArray[Any],
                      src: NDArray[np.int64]) -> tuple[Any, IndexParams]:
        t0 = time.perf_counter()
        base = self.base.cameras.get(ns) if self.base is not None else None
        if base is not None and _extends(base, stamps, self.dim):
            faiss = faiss_or_none()
            index = faiss.clone_index(base.index)
            new_row_of_old = np.searchsorted(stamps, np.asarray(base.stamps_ns))
            if not np.array_equal(new_row_of_old, np.arange(len(base))):
                renumber(index, new_row_of_old)
            fresh = np.setdiff1d(np.arange(stamps.size), new_row_of_old, assume_unique=True)
            for a in range(0, fresh.size, 65536):
                ids = fresh[a : a + 65536]
                add_with_ids(index, np.asarray(spill[src[ids]], np.float32), ids.astype(np.int64), base.params.spill)
            log.info("%s: %s: index extended by %d rows to %d (%.1f s, quantizer of the first build kept)",
                     map_path, ns, fresh.size, stamps.size, time.perf_counter() - t0)
            return index, base.params
        params = IndexParams.for_size(int(stamps.size), self.dim)
        rows = _Gather(spill, src)
        index = train_ivfpq(training_sample(rows, params), params)  # type: ignore[arg-type]
        add_rows(index, rows, 0, params.spill)  # type: ignore[arg-type]
        log.info("%s: %s: IVF-PQ index of %d rows (%d cells, %d bytes a row) in %.1f s", map_path, ns,
                 stamps.size, params.nlist, params.m, time.perf_counter() - t0)
        return index, params


def _extends(base: CameraIndex, stamps: NDArray[np.int64], dim: int) -> bool:
    """Whether every row of ``base`` is still a row of the grown camera (then its codes stay)."""
    old = np.asarray(base.stamps_ns)
    if base.descriptors.shape[1] != dim or old.size > stamps.size:
        return False
    at = np.searchsorted(stamps, old)
    return bool(np.all(at < stamps.size) and np.array_equal(stamps[np.minimum(at, stamps.size - 1)], old))


class _Gather:
    """Rows ``spill[src[i]]`` without gathering them all at once (an array-like for
    training_sample and add_rows)."""

    def __init__(self, spill: NDArray[Any], src: NDArray[np.int64]) -> None:
        self.spill = spill
        self.src = src
        self.shape = (int(src.size), int(spill.shape[1]))

    def __getitem__(self, key: Any) -> NDArray[np.float32]:
        return np.asarray(self.spill[self.src[key]], np.float32)


def _blocks(spill: NDArray[Any], src: NDArray[np.int64], rows: int = 65536) -> Iterator[NDArray[np.float32]]:
    for a in range(0, src.size, rows):
        yield np.asarray(spill[src[a : a + rows]], np.float32)
