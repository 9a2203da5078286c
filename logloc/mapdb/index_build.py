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
    FileRows,
    IndexParams,
    MapIndex,
    add_rows,
    add_with_ids,
    faiss_or_none,
    faiss_threads,
    index_file_name,
    renumber,
    train_ivfpq,
    train_refine,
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
        based = set(self.base.cameras) if self.base is not None and self.kind != INDEX_NONE else set()
        try:
            for f in self._files.values():
                f.close()
            for ns in sorted(set(self._files) | based):
                by_stamp = self._row_of[ns]
                new = np.array(sorted(s for s in by_stamp if s in self._posed[ns]), np.int64)
                base = self.base.cameras[ns] if self.base is not None and ns in based else None
                if base is not None and not _extends(base, self.dim):
                    base = None
                total = new.size + (len(base) if base is not None else 0)
                if total == 0 or not (base is not None or wants_index(self.kind, int(total))):
                    continue
                if faiss_or_none() is None:
                    log.warning("%s: %s: no stored index (faiss-cpu is not installed)", map_path, ns)
                    continue
                spill = (np.memmap(self._spill_path(ns), np.float32, "r", shape=(self._count[ns], self.dim))
                         if self._count[ns] else np.empty((0, self.dim), np.float32))
                spills.append(spill)
                src = np.array([by_stamp[int(s)] for s in new], np.int64)
                if base is not None:
                    cam = self._extended(map_path, ns, base, new, spill, src)
                else:
                    index, params, refine = self._trained(map_path, ns, new, spill, src)
                    cam = CameraRows(ns, new, _blocks(spill, src), index, params, self.dim, refine)
                cams.append(cam)
                rows_of[ns] = int(cam.stamps_ns.size)
            if not cams:
                return None
            name = index_file_name(map_path.name, build_id)
            write_index_file(map_path.parent / name, build_id, self.metric, cams)
            return {"file": name, "build_id": build_id, "kind": INDEX_IVFPQ, "cameras": rows_of}
        finally:
            for f in self._files.values():
                f.close()
            del spills

    def _spill_path(self, ns: str) -> Path:
        return self.scratch / f"index-{list(self._files).index(ns)}.f32"

    def _extended(self, map_path: Path, ns: str, base: CameraIndex, new: NDArray[np.int64], spill: NDArray[Any],
                  src: NDArray[np.int64]) -> CameraRows:
        """The base camera's index with the new rows encoded by its trained quantizer (no
        retraining: the old rows' candidates do not move); its rows copied from the base file."""
        t0 = time.perf_counter()
        old = np.asarray(base.stamps_ns)
        dup = np.isin(new, old)
        if dup.any():
            log.warning("%s: %s: %d new images have the stamp of a map image; the map's are kept in the index",
                        map_path, ns, int(dup.sum()))
            new, src = new[~dup], src[~dup]
        stamps = np.union1d(old, new)
        at_old, at_new = np.searchsorted(stamps, old), np.searchsorted(stamps, new)
        faiss = faiss_or_none()
        index = faiss.clone_index(base.index)
        if not np.array_equal(at_old, np.arange(old.size)):
            renumber(index, at_old)
        for a in range(0, new.size, 65536):
            add_with_ids(index, np.asarray(spill[src[a : a + 65536]], np.float32), at_new[a : a + 65536],
                         base.params.spill)
        refine = None
        if base.refine is not None and np.array_equal(at_old, np.arange(old.size)):  # new rows after the old
            refine = faiss.clone_index(base.refine)
            for a in range(0, new.size, 65536):
                with faiss_threads(min(new.size, 65536)):
                    refine.add(np.asarray(spill[src[a : a + 65536]], np.float32))
        elif base.refine is not None:  # its codes in row order: the old ones moved to their new rows
            refine = faiss.clone_index(base.refine)
            size = int(refine.sa_code_size())
            codes = np.empty((stamps.size, size), np.uint8)
            codes[at_old] = faiss.vector_to_array(base.refine.codes).reshape(old.size, size)
            for a in range(0, new.size, 65536):
                codes[at_new[a : a + 65536]] = refine.sa_encode(np.asarray(spill[src[a : a + 65536]], np.float32))
            refine.reset()
            faiss.copy_array_to_vector(codes.ravel(), refine.codes)
            refine.ntotal = int(stamps.size)
        log.info("%s: %s: index extended by %d rows to %d (%.1f s, quantizer of the first build kept)",
                 map_path, ns, new.size, stamps.size, time.perf_counter() - t0)
        return CameraRows(ns, stamps, _merged_blocks(base.descriptors, at_old, spill, src, at_new, stamps.size),
                          index, base.params, self.dim, refine)

    def _trained(self, map_path: Path, ns: str, stamps: NDArray[np.int64], spill: NDArray[Any],
                 src: NDArray[np.int64]) -> tuple[Any, IndexParams, Any]:
        t0 = time.perf_counter()
        params = IndexParams.for_size(int(stamps.size), self.dim)
        rows = _Gather(spill, src)
        sample = training_sample(rows, params)  # type: ignore[arg-type]
        index, refine = train_ivfpq(sample, params), train_refine(sample, params)
        add_rows(index, rows, 0, params.spill, refine=refine)  # type: ignore[arg-type]
        log.info("%s: %s: IVF-PQ index of %d rows (%d cells, %d %d-bit codes a row, %d refinement bytes) in %.1f s",
                 map_path, ns, stamps.size, params.nlist, params.m, params.nbits, params.refine_m,
                 time.perf_counter() - t0)
        return index, params, refine


def _extends(base: CameraIndex, dim: int) -> bool:
    """Whether the base camera's index can take the new rows (same dimension)."""
    return int(base.descriptors.shape[1]) == dim


def _merged_blocks(old: NDArray[Any], at_old: NDArray[np.int64], spill: NDArray[Any], src: NDArray[np.int64],
                   at_new: NDArray[np.int64], n: int, rows: int = 65536) -> Iterator[NDArray[np.float32] | FileRows]:
    """The grown camera's rows in stamp order: the new ones in blocks of ``rows``, the base
    file's rows between them as runs copied from that file (no old row read into memory)."""
    mm: Any = old
    raw = isinstance(mm, np.memmap) and mm.filename is not None
    dim = int(old.shape[1])
    pos, i_old, i_new = 0, 0, 0
    while pos < n:
        if i_new < at_new.size and at_new[i_new] == pos:  # a run of new rows
            j = i_new
            while j < at_new.size and j - i_new < rows and at_new[j] == pos + (j - i_new):
                j += 1
            yield np.asarray(spill[src[i_new:j]], np.float32)
            pos, i_new = pos + (j - i_new), j
            continue
        end = int(at_new[i_new]) if i_new < at_new.size else n  # old rows up to the next new one
        k = end - pos
        if raw:
            yield FileRows(str(mm.filename), int(mm.offset) + 4 * dim * i_old, k, dim)
        else:
            for a in range(0, k, rows):
                yield np.asarray(old[i_old + a : i_old + min(k, a + rows)], np.float32)
        pos, i_old = end, i_old + k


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
