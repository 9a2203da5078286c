"""A map's stored search index: per camera an IVF-PQ index (faiss) trained once at build time
and the float32 descriptors it re-ranks from, in one sidecar file memory-mapped at load.

The file lies beside the map as ``<map name>.<build id>.index`` and the map's ``logloc.map``
metadata names it (``index``: file, build id, kind); a map without one (older maps, small
maps) loads as before. Layout: an 8-byte magic, then per camera its stamps (int64, the map
camera's row order: sorted stamps), its descriptors (float32, rows aligned with the stamps)
and its serialized faiss index, each 64-byte aligned; a JSON footer with the offsets, its
length (uint64) and the magic again. Only the faiss index (PQ codes: ``m`` bytes a row) is
read into memory; a query reads its short list of descriptor rows from the map.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import struct
import uuid
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from logloc.errors import KIND_CORRUPT, KIND_UNSUPPORTED, MapError, UsageError
from logloc.io.atomic import atomic_path
from logloc.io.mcap_copy import copy_range

log = logging.getLogger(__name__)

INDEX_AUTO = "auto"  # a stored index for every camera of at least INDEX_MIN_ROWS images
INDEX_NONE = "none"
INDEX_IVFPQ = "ivfpq"  # faiss IndexIVFPQ (L2 coarse cells + product codes), exact re-rank
INDEX_KINDS = (INDEX_AUTO, INDEX_NONE, INDEX_IVFPQ)
# Below this many images a camera's in-memory search (quantized, exact) is as fast and exact:
# no stored index. Above it the quantized backend's memory (5 bytes a dimension a row) grows.
INDEX_MIN_ROWS = 50_000
MAGIC = b"LOGLOCIX"
FORMAT = 1
_ALIGN = 64
BIG_CALL_ROWS = 16384


@contextlib.contextmanager
def faiss_threads(rows: int) -> Iterator[None]:
    """One OpenMP thread for faiss calls on fewer than BIG_CALL_ROWS rows: their threads spin
    between calls, and on a loaded 2-core machine adding 100 rows took 4.7 s with two threads
    against 0.04 s with one (a query: alike). Big calls keep every thread."""
    faiss = faiss_or_none()
    if faiss is None or rows >= BIG_CALL_ROWS:
        yield
        return
    prev = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(1)
    try:
        yield
    finally:
        faiss.omp_set_num_threads(prev)


def faiss_or_none() -> Any:
    try:
        import faiss  # deferred on purpose: an optional dependency (the search extra)
    except ImportError:
        return None
    return faiss


@dataclass(frozen=True)
class IndexParams:
    """A stored index's shape: ``nlist`` coarse cells (L2), ``m`` product sub-quantizers of
    ``nbits`` bits (4: searched with faiss's SIMD fast-scan kernels, ``m / 2`` bytes a row),
    ``nprobe`` cells probed per query, ``shortlist`` candidates taken from those codes. Each
    row is stored in its ``spill`` nearest cells: a query under another condition than the
    map's lands beside its place's cells, and a second cell per row found more of them than
    probing twice as many cells. With ``refine_m`` > 0 the shortlist is ranked again by finer
    product codes of every row (``refine_m`` bytes a row, in memory) and only its ``rerank``
    best are re-ranked exactly from the stored float32 rows; else the whole shortlist is."""

    nlist: int
    m: int
    nprobe: int
    shortlist: int
    nbits: int = 8
    spill: int = 2
    refine_m: int = 0
    rerank: int = 0

    @staticmethod
    def for_size(n: int, dim: int) -> IndexParams:
        """Defaults by map size, tuned with scripts/bench_query.py on held-apart queries (not
        the ones it reports): at 1M x 1024-D 1,000 cells, 64 bytes a row (128 4-bit codes),
        250 probes, 4,096 candidates, refined by 256-byte codes to the 64 re-ranked exactly
        (256 held-apart queries: 150, 170 and 188 probes all top-1 0.992; 512 more: 128 / 150 /
        188 / 256 probes 0.982 / 0.984 / 0.988 / 0.990).
        64, not 32: a row lies in 2 cells, so the refined list holds each candidate about twice
        (the exact L2 top 8 held the exact L1 top-1 of every query: ~32 distinct rows suffice)."""
        nlist = int(min(1024, max(1, min(n // 39, round(math.sqrt(n))))))
        m = _divisor_at_most(dim, max(1, dim // 8))
        nbits = int(max(1, min(4, math.floor(math.log2(max(2, n // 4))))))  # a tiny map: fewer codes
        return IndexParams(nlist=nlist, m=m, nprobe=min(nlist, max(1, round(nlist * 0.25))), shortlist=4096,
                           nbits=nbits, spill=2, refine_m=_divisor_at_most(dim, max(1, dim // 4)), rerank=64)

    @property
    def exact_rows(self) -> int:
        """Rows a query re-ranks exactly."""
        return self.rerank if self.refine_m else self.shortlist


def _divisor_at_most(dim: int, most: int) -> int:
    return max((d for d in range(1, min(dim, most) + 1) if dim % d == 0), default=1)


def wants_index(kind: str, rows: int) -> bool:
    if kind not in INDEX_KINDS:
        raise UsageError(f"unknown --index-kind '{kind}'; choose one of: {', '.join(INDEX_KINDS)}")
    return kind == INDEX_IVFPQ or (kind == INDEX_AUTO and rows >= INDEX_MIN_ROWS)


def train_ivfpq(sample: NDArray[np.float32], params: IndexParams, seed: int = 0) -> Any:
    """An empty IndexIVFPQ (L2) trained on ``sample`` rows."""
    faiss = faiss_or_none()
    if faiss is None:
        raise UsageError("a stored search index needs faiss-cpu: pip install 'logloc[search]' (or --index-kind none)")
    dim = sample.shape[1]
    quantizer = faiss.IndexFlatL2(dim)
    index = faiss.IndexIVFPQ(quantizer, dim, params.nlist, params.m, params.nbits)
    # 10 k-means rounds (faiss: 25) train as well on a descriptor sample, 2.5x sooner
    for cp in (index.cp, index.pq.cp):
        cp.seed = seed
        cp.niter = 10
    index.train(np.ascontiguousarray(sample, np.float32))
    index.nprobe = params.nprobe
    return index


def train_refine(sample: NDArray[np.float32], params: IndexParams, seed: int = 0) -> Any:
    """An empty IndexPQ (``refine_m`` 8-bit codes of each whole row) trained on ``sample``, or
    None where ``params`` want no refinement."""
    if not params.refine_m:
        return None
    faiss = faiss_or_none()
    bits = int(max(1, min(8, math.floor(math.log2(max(2, sample.shape[0]))))))  # a tiny map: fewer codes
    refine = faiss.IndexPQ(sample.shape[1], params.refine_m, bits)
    refine.pq.cp.seed = seed
    refine.pq.cp.niter = 10
    refine.train(np.ascontiguousarray(sample, np.float32))
    return refine


def training_sample(rows: NDArray[Any], params: IndexParams, seed: int = 0) -> NDArray[np.float32]:
    """Rows to train on: up to 64 per cell (at least 40 x 256 for the product codes)."""
    n = rows.shape[0]
    want = min(n, max(64 * params.nlist, 40 * 256))
    pick = np.sort(np.random.default_rng(seed).choice(n, want, replace=False))
    return np.ascontiguousarray(rows[pick], np.float32)


def add_with_ids(index: Any, x: NDArray[np.float32], ids: NDArray[np.int64], spill: int) -> None:
    """Add rows ``x`` with ``ids``, each into its ``spill`` nearest cells."""
    faiss = faiss_or_none()
    x = np.ascontiguousarray(x, np.float32)
    ids = np.ascontiguousarray(ids, np.int64)
    with faiss_threads(x.shape[0]):
        if spill <= 1:
            index.add_with_ids(x, ids)
            return
        ivf = faiss.extract_index_ivf(index)
        _, cells = ivf.quantizer.search(x, min(spill, ivf.nlist))
        for j in range(cells.shape[1]):
            col = np.ascontiguousarray(cells[:, j], np.int64)
            ivf.add_core(x.shape[0], faiss.swig_ptr(x), faiss.swig_ptr(ids), faiss.swig_ptr(col), None)


def add_rows(index: Any, rows: NDArray[Any], first_id: int, spill: int = 1, chunk: int = 65536,
             refine: Any = None) -> None:
    """Add ``rows`` (memory map or array) to ``index`` with ids ``first_id, first_id + 1, ...``
    (and to ``refine``, whose codes are in id order: it must hold ``first_id`` rows)."""
    if refine is not None and refine.ntotal != first_id:
        raise MapError(f"refinement codes hold {refine.ntotal} rows, not the {first_id} before these")
    for a in range(0, rows.shape[0], chunk):
        blk = np.ascontiguousarray(rows[a : a + chunk], np.float32)
        add_with_ids(index, blk, np.arange(first_id + a, first_id + a + blk.shape[0], dtype=np.int64), spill)
        if refine is not None:
            with faiss_threads(blk.shape[0]):
                refine.add(blk)


def renumber(index: Any, new_id_of: NDArray[np.int64]) -> None:
    """Replace every stored id ``i`` by ``new_id_of[i]`` (rows re-sorted after an append)."""
    faiss = faiss_or_none()
    ivf = faiss.extract_index_ivf(index)
    inv = ivf.invlists
    for lst in range(ivf.nlist):
        size = inv.list_size(lst)
        if not size:
            continue
        ids = faiss.rev_swig_ptr(inv.get_ids(lst), size).copy()
        codes = faiss.rev_swig_ptr(inv.get_codes(lst), size * inv.code_size).copy()
        fresh = np.ascontiguousarray(new_id_of[ids], np.int64)
        inv.update_entries(lst, 0, size, faiss.swig_ptr(fresh), faiss.swig_ptr(codes))


class CameraIndex:
    """One map camera's stored index: :meth:`candidates` from the product codes, ``descriptors``
    a read-only memory map of the float32 rows (the map camera's rows, sorted by stamp).

    The faiss index is read from the file when first used: for queries (4-bit codes) it is
    turned into faiss's fast-scan layout (SIMD kernels) and, with refinement codes, wrapped
    so that its shortlist is ranked again by them; the stored form is kept only for an append
    (:attr:`index`), not beside the fast-scan one."""

    def __init__(self, namespace: str, kind: str, index: Any, stamps_ns: NDArray[np.int64],
                 descriptors: NDArray[Any], params: IndexParams, refine: Any = None,
                 load: Any = None) -> None:
        self.namespace = namespace
        self.kind = kind
        self._index = index
        self._load = load  # () -> the stored faiss index, read again from the file
        self.refine = refine
        self.stamps_ns = stamps_ns
        self._descriptors = descriptors
        self.params = params
        self.shortlist = params.exact_rows
        self._searcher: Any = None
        self._fd = -1
        self._offset = int(getattr(descriptors, "offset", 0))

    @property
    def index(self) -> Any:
        """The stored faiss index (IndexIVFPQ), as trained and filled at build time."""
        if self._index is None:
            self._index = self._load()
        return self._index

    def _search_index(self) -> Any:
        if self._searcher is None:
            faiss = faiss_or_none()
            plain, self._index = self.index, None
            fast = (faiss.IndexIVFPQFastScan(plain) if plain.pq.nbits == 4 and hasattr(faiss, "IndexIVFPQFastScan")
                    else plain)
            fast.nprobe = self.params.nprobe
            if fast is not plain:
                del plain
            if self.refine is not None:
                fast.ntotal = len(self)  # rows, not codes (a row is in `spill` cells): IndexRefine checks it
                self._fast = fast
                self._searcher = faiss.IndexRefine(fast, self.refine)
            else:
                self._searcher = fast
        return self._searcher

    @property
    def descriptors(self) -> NDArray[Any]:
        return self._descriptors

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])

    @property
    def nbytes(self) -> int:
        """Bytes held in memory: codes and ids (once per cell a row is in), coarse centroids,
        product codebooks."""
        dim = self._descriptors.shape[1]
        code = -(-self.params.m * self.params.nbits // 8)
        return int(len(self) * self.params.spill * (code + 8) + self.params.nlist * dim * 4
                   + (1 << self.params.nbits) * dim * 4 + len(self) * self.params.refine_m)

    def rows(self, ids: NDArray[np.int64]) -> NDArray[np.float32]:
        """Descriptor rows ``ids`` (sorted, unique) read from the file, not through the memory
        map: the page cache holds them, not this process (a query's RSS stays its own)."""
        mm: Any = self._descriptors
        if not isinstance(mm, np.memmap) or mm.filename is None:
            return np.asarray(self._descriptors[ids], np.float32)
        dim = mm.shape[1]
        out = np.empty((ids.size, dim), np.float32)
        if self._fd < 0:
            self._fd = os.open(mm.filename, os.O_RDONLY)
        row = 4 * dim
        view = memoryview(out).cast("B")  # type: ignore[arg-type]
        for j, i in enumerate(ids.tolist()):
            got = os.preadv(self._fd, [view[j * row : (j + 1) * row]], self._offset + i * row)
            if got != row:
                raise MapError(f"{mm.filename}: index file cut off at row {i}", kind=KIND_CORRUPT)
        return out

    def __del__(self) -> None:
        if getattr(self, "_fd", -1) >= 0:
            os.close(self._fd)

    def candidates(self, q: NDArray[np.float32], c: int) -> NDArray[np.int64]:
        """(Q, c) map rows nearest in approximate L2, best first; -1 where a list ran short.
        With refinement codes: the ``shortlist`` best by the fast-scan codes ranked again by
        the finer ones, their best ``c`` returned."""
        searcher = self._search_index()
        if self.refine is not None:
            searcher.k_factor = max(1.0, self.params.shortlist / max(1, c))
        # queries: one thread (two were slower on a loaded 2-core machine: threads spin)
        with faiss_threads(0):
            _, ids = searcher.search(np.ascontiguousarray(q, np.float32), c)
        return np.asarray(ids, np.int64)


@dataclass
class MapIndex:
    """A loaded index file: its build id and its cameras by namespace."""

    path: Path
    build_id: str
    metric: str
    cameras: dict[str, CameraIndex]

    @property
    def size_bytes(self) -> int:
        return self.path.stat().st_size


def index_file_name(map_name: str, build_id: str) -> str:
    return f"{map_name}.{build_id}.index"


def new_build_id() -> str:
    return uuid.uuid4().hex[:16]


def _pad(f: Any) -> int:
    pos = f.tell()
    extra = (-pos) % _ALIGN
    if extra:
        f.write(b"\0" * extra)
    return int(pos + extra)


@dataclass(frozen=True)
class FileRows:
    """``rows`` float32 rows of ``dim`` lying at ``offset`` in the file ``path`` (an older
    index file's): written by a copy in the kernel, not read into memory."""

    path: str
    offset: int
    rows: int
    dim: int


def _write_rows(f: Any, rows: Iterator[NDArray[Any] | FileRows]) -> tuple[int, int]:
    off = _pad(f)
    n = 0
    for blk in rows:
        if isinstance(blk, FileRows):
            with open(blk.path, "rb") as src:
                copy_range(src, blk.offset, 4 * blk.rows * blk.dim, f)
            n += blk.rows
            continue
        f.write(memoryview(np.ascontiguousarray(blk, np.float32)).cast("B"))  # type: ignore[arg-type]  # no copy
        n += blk.shape[0]
    return off, n


@dataclass
class CameraRows:
    """What one camera's index file section is written from: the stamps (row order), the
    rows as blocks (so a 4 GB camera is never in memory at once) and the filled index."""

    namespace: str
    stamps_ns: NDArray[np.int64]
    blocks: Iterator[NDArray[Any] | FileRows]
    index: Any
    params: IndexParams
    dim: int
    refine: Any = None


def write_index_file(target: Path, build_id: str, metric: str, cameras: list[CameraRows]) -> None:
    """Write the index file atomically (temporary name, renamed when complete)."""
    faiss = faiss_or_none()
    footer: dict[str, Any] = {"format": FORMAT, "build_id": build_id, "metric": metric, "cameras": {}}
    with atomic_path(target) as tmp, tmp.open("wb") as f:
        f.write(MAGIC)
        for cam in cameras:
            st_off = _pad(f)
            f.write(np.ascontiguousarray(cam.stamps_ns, np.int64).tobytes())
            d_off, n = _write_rows(f, cam.blocks)
            if n != cam.stamps_ns.shape[0] or cam.index.ntotal != n * min(cam.params.spill, cam.params.nlist):
                raise MapError(f"{target}: index of {cam.namespace} has {cam.index.ntotal} codes and {n} rows "
                               f"for {cam.stamps_ns.shape[0]} images", path=target, kind=KIND_CORRUPT)
            blob = faiss.serialize_index(cam.index)
            f_off = _pad(f)
            f.write(blob.tobytes())
            entry = {
                "kind": INDEX_IVFPQ, "rows": n, "dim": cam.dim, "stamps": st_off, "descriptors": d_off,
                "faiss": [f_off, int(blob.size)], "nlist": cam.params.nlist, "m": cam.params.m,
                "nprobe": cam.params.nprobe, "shortlist": cam.params.shortlist, "nbits": cam.params.nbits,
                "spill": cam.params.spill, "refine_m": 0, "rerank": 0}
            if cam.refine is not None:
                if cam.refine.ntotal != n:
                    raise MapError(f"{target}: refinement codes of {cam.namespace} hold {cam.refine.ntotal} rows, "
                                   f"not {n}", path=target, kind=KIND_CORRUPT)
                blob = faiss.serialize_index(cam.refine)
                entry.update({"refine": [_pad(f), int(blob.size)], "refine_m": cam.params.refine_m,
                              "rerank": cam.params.rerank})
                f.write(blob.tobytes())
            footer["cameras"][cam.namespace] = entry
        raw = json.dumps(footer, sort_keys=True).encode()
        f.write(raw)
        f.write(struct.pack("<Q", len(raw)))
        f.write(MAGIC)
        f.flush()  # renamed when complete (atomic_path), as every output; no fsync, as the map's MCAP


def read_footer(path: Path) -> dict[str, Any]:
    """The index file's footer (offsets, parameters).

    Raises:
        MapError: not an index file, or cut off."""
    try:
        with path.open("rb") as f:
            head = f.read(len(MAGIC))
            f.seek(0, os.SEEK_END)
            size = f.tell()
            if head != MAGIC or size < 2 * len(MAGIC) + 8:
                raise MapError(f"{path}: not a logloc index file", path=path, kind=KIND_CORRUPT)
            f.seek(size - len(MAGIC) - 8)
            (length,) = struct.unpack("<Q", f.read(8))
            if f.read(len(MAGIC)) != MAGIC or length > size:
                raise MapError(f"{path}: index file is cut off (no footer)", path=path, kind=KIND_CORRUPT)
            f.seek(size - len(MAGIC) - 8 - length)
            footer: dict[str, Any] = json.loads(f.read(length))
    except (OSError, ValueError) as err:
        raise MapError(f"{path}: cannot read index file: {err}", path=path, kind=KIND_CORRUPT) from err
    if footer.get("format") != FORMAT:
        raise MapError(f"{path}: index format {footer.get('format')} (this logloc reads {FORMAT}): "
                       "rebuild it with logloc map index", path=path, kind=KIND_UNSUPPORTED)
    return footer


def open_index(path: Path, build_id: str | None = None) -> MapIndex:
    """Open an index file: faiss indexes in memory, stamps and descriptors memory-mapped.

    Raises:
        MapError: not an index file, damaged, of another build than ``build_id``, or faiss
            missing."""
    footer = read_footer(path)
    if build_id is not None and footer.get("build_id") != build_id:
        raise MapError(f"{path}: index of another build of the map ({footer.get('build_id')}, map says {build_id})",
                       path=path, kind=KIND_CORRUPT)
    faiss = faiss_or_none()
    if faiss is None:
        raise MapError(f"{path}: reading a stored index needs faiss-cpu: pip install 'logloc[search]'", path=path,
                       kind=KIND_UNSUPPORTED)
    cameras: dict[str, CameraIndex] = {}
    try:
        for ns, c in footer["cameras"].items():
            n, dim = int(c["rows"]), int(c["dim"])
            stamps = np.memmap(path, np.int64, "r", offset=int(c["stamps"]), shape=(n,))
            desc = np.memmap(path, np.float32, "r", offset=int(c["descriptors"]), shape=(n, dim))
            index = _read_faiss(path, c["faiss"])
            refine = _read_faiss(path, c["refine"]) if c.get("refine") else None
            params = IndexParams(int(c["nlist"]), int(c["m"]), int(c["nprobe"]), int(c["shortlist"]),
                                 int(c.get("nbits", 8)), int(c.get("spill", 1)),
                                 int(c.get("refine_m", 0)) if refine is not None else 0, int(c.get("rerank", 0)))
            cameras[ns] = CameraIndex(ns, str(c["kind"]), index, stamps, desc, params, refine,
                                      load=lambda at=c["faiss"]: _read_faiss(path, at))
    except (KeyError, TypeError, ValueError, RuntimeError, OSError) as err:
        raise MapError(f"{path}: damaged index file: {err}", path=path, kind=KIND_CORRUPT) from err
    return MapIndex(path, str(footer["build_id"]), str(footer.get("metric", "")), cameras)


def _read_faiss(path: Path, at: list[int]) -> Any:
    with path.open("rb") as f:
        f.seek(int(at[0]))
        blob = np.frombuffer(f.read(int(at[1])), np.uint8)
    return faiss_or_none().deserialize_index(blob)


def map_index_meta(meta: Mapping[str, Any]) -> dict[str, Any] | None:
    """The ``index`` entry of a map's metadata (None: the map has no stored index)."""
    raw = meta.get("index")
    if not raw:
        return None
    out = json.loads(raw) if isinstance(raw, str) else dict(raw)
    return out if out.get("file") else None


def stale_index_files(map_path: Path, keep: str | None) -> list[Path]:
    """Index files beside ``map_path`` of builds other than ``keep`` (left by an earlier build
    or an interrupted append)."""
    return [p for p in map_path.parent.glob(f"{map_path.name}.*.index") if p.name != keep]
