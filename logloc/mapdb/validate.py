"""Checks of a map's records at load: the ``logloc.map`` metadata keys (their JSON and types)
and each map image's pose and descriptor, so that a damaged map fails in one line naming the
map and the key or record at fault, and one bad image among many is skipped and counted."""

from __future__ import annotations

import json
import logging
import math
import struct
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from logloc.descriptors.base import METRICS
from logloc.errors import KIND_CORRUPT, MapError

log = logging.getLogger(__name__)
T = TypeVar("T")

# 2: local features, map points and camera intrinsics (logloc.refine), and the metadata's
# "traversals": each map image's traversal (source log); version 1 maps (no local features,
# one traversal per camera) still load, as retrieval-only maps. A newer version is refused.
MAP_FORMAT_VERSION = "2"
# Keys whose value is JSON, and the type each must hold.
JSON_KEYS: dict[str, type] = {"cameras": list, "sources": list, "traversals": dict, "index": dict}
# Keys whose value is a whole number written as text.
INT_KEYS = ("dim", "frames", "without_pose")
# A stored quaternion's norm may stray a little from 1 (rounding); beyond this it is no rotation.
_QUAT_NORM_TOL = 0.05


@dataclass
class MapMeta:
    """The metadata record with its JSON keys parsed and checked."""

    record: dict[str, Any]
    cameras: dict[str, dict[str, Any]] = field(default_factory=dict)  # by namespace
    traversals: dict[str, list[list[int]]] = field(default_factory=dict)  # by namespace, sorted runs


def _bad(path: Path, what: str) -> MapError:
    return MapError(f"{path}: map metadata {what}", path=path, kind=KIND_CORRUPT)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def read_map_meta(path: Path, record: dict[str, str]) -> MapMeta:
    """The ``logloc.map`` record, every key checked.

    Raises:
        MapError: a key's value is not what build-map writes (garbage JSON, a string where a
            list belongs, a non-number in ``traversals``, ...), naming the key.
    """
    out: dict[str, Any] = dict(record)
    for key, value in record.items():
        if not isinstance(value, str):
            raise _bad(path, f"key '{key}' is not text")
    for key, kind in JSON_KEYS.items():
        if key not in record:
            continue
        try:
            value = json.loads(record[key])
        except (json.JSONDecodeError, RecursionError) as err:
            raise _bad(path, f"key '{key}' is not valid JSON ({err})") from err
        if not isinstance(value, kind):
            raise _bad(path, f"key '{key}' holds {type(value).__name__}, not a JSON "
                       f"{'list' if kind is list else 'object'}")
        out[key] = value
    for key in INT_KEYS:
        if key in record:
            try:
                n = int(record[key])
            except ValueError:
                raise _bad(path, f"key '{key}' is {record[key][:40]!r}, not a whole number") from None
            if n < 0 or (key == "dim" and n == 0):
                raise _bad(path, f"key '{key}' is {n}")
    if "metric" in record and record["metric"] not in METRICS:
        raise _bad(path, f"key 'metric' is {record['metric'][:40]!r}, not one of {', '.join(METRICS)}")
    for key in ("method", "method_id", "format_version", "local_features"):
        if key in record and not record[key].strip():
            raise _bad(path, f"key '{key}' is empty")
    version = record.get("format_version", "1")
    if not version.isdigit() or not 1 <= int(version) <= int(MAP_FORMAT_VERSION):
        raise _bad(path, f"key 'format_version' is {version[:20]!r}: this logloc reads map formats 1 to "
                   f"{MAP_FORMAT_VERSION} (a newer logloc wrote it?)")
    meta = MapMeta(out)
    for i, cam in enumerate(out.get("cameras", [])):
        meta.cameras[_camera_namespace(path, i, cam)] = cam
    for ns, runs in out.get("traversals", {}).items():
        meta.traversals[ns] = _runs(path, ns, runs)
    for i, src in enumerate(out.get("sources", [])):
        if not isinstance(src, dict) or not isinstance(src.get("path", ""), str):
            raise _bad(path, f"key 'sources': entry {i} is {type(src).__name__}, not an object with a path")
    index = out.get("index")
    if index is not None and index and not isinstance(index.get("file", ""), str):
        raise _bad(path, "key 'index': 'file' is not a file name")
    return meta


def _camera_namespace(path: Path, i: int, cam: Any) -> str:
    if not isinstance(cam, dict):
        raise _bad(path, f"key 'cameras': entry {i} is {type(cam).__name__}, not an object")
    ns = cam.get("namespace")
    if not isinstance(ns, str) or not ns:
        raise _bad(path, f"key 'cameras': entry {i} has no namespace")
    for key in ("name", "distortion_model"):
        if key in cam and not isinstance(cam[key], str):
            raise _bad(path, f"key 'cameras': camera {ns}: '{key}' is {type(cam[key]).__name__}, not text")
    for key in ("frames", "without_pose"):
        if key in cam and not _is_int(cam[key]):
            raise _bad(path, f"key 'cameras': camera {ns}: '{key}' is not a whole number")
    damaged = cam.get("damaged", {})
    if not isinstance(damaged, dict) or not all(_is_int(v) for v in damaged.values()):
        raise _bad(path, f"key 'cameras': camera {ns}: 'damaged' is not counts by reason")
    for key in ("intrinsics", "camera_info"):
        if key in cam and cam[key] is not None:
            _check_calibration(path, ns, key, cam[key])
    return ns


def _check_calibration(path: Path, ns: str, key: str, d: Any) -> None:
    where = f"key 'cameras': camera {ns}: '{key}'"
    if not isinstance(d, dict):
        raise _bad(path, f"{where} is {type(d).__name__}, not an object")
    for size in ("width", "height"):
        if size in d and (not _is_int(d[size]) or d[size] <= 0):
            raise _bad(path, f"{where}: {size} {d[size]!r} is not a positive whole number")
    for f in ("fx", "fy"):
        if f in d and (not _is_num(d[f]) or d[f] <= 0):
            raise _bad(path, f"{where}: {f} {d[f]!r} is not a positive number")
    for f in ("cx", "cy"):
        if f in d and not _is_num(d[f]):
            raise _bad(path, f"{where}: {f} {d[f]!r} is not a finite number")
    for f in ("dist", "k", "d"):
        if f in d and (not isinstance(d[f], list) or not all(_is_num(v) for v in d[f])):
            raise _bad(path, f"{where}: '{f}' is not a list of finite numbers")
    if "k" in d and len(d["k"]) != 9:
        raise _bad(path, f"{where}: 'k' has {len(d['k'])} numbers, not 9")


def _runs(path: Path, ns: Any, runs: Any) -> list[list[int]]:
    if not isinstance(runs, list) or not all(
            isinstance(r, list) and len(r) == 2 and all(_is_int(v) for v in r) for r in runs):
        raise _bad(path, f"key 'traversals': camera {ns}: not a list of [first stamp, traversal] whole-number pairs")
    return sorted(runs)


def one_length(path: Path, ns: str, by_stamp: dict[int, NDArray[np.float32]]) -> dict[int, NDArray[np.float32]]:
    """One camera's descriptors by stamp, without those of another length than most (a
    damaged record that still parses); the ones left out are counted in a warning."""
    if not by_stamp:
        return by_stamp
    lengths = Counter(int(v.shape[0]) for v in by_stamp.values())
    if len(lengths) == 1:
        return by_stamp
    common = lengths.most_common(1)[0][0]
    kept = {s: v for s, v in by_stamp.items() if v.shape[0] == common}
    log.warning("%s: camera %s: %d of %d map descriptors skipped (not %d values long)", path, ns,
                len(by_stamp) - len(kept), len(by_stamp), common)
    return kept


def usable_images(path: Path, ns: str, t_xyz: NDArray[np.float64], q_xyzw: NDArray[np.float64],
                  vectors: NDArray[np.float32] | None) -> NDArray[np.bool_]:
    """Which map images of one camera can be used: a finite position, a finite rotation
    quaternion of norm near 1, a finite descriptor (when ``vectors`` is given). A skipped
    image is counted in one warning per camera."""
    norms = np.linalg.norm(q_xyzw, axis=1) if q_xyzw.size else np.zeros(0)
    ok = np.isfinite(t_xyz).all(axis=1) & np.isfinite(q_xyzw).all(axis=1) & (np.abs(norms - 1.0) <= _QUAT_NORM_TOL)
    bad_pose = int((~ok).sum())
    bad_desc = 0
    if vectors is not None and vectors.size:
        finite = np.isfinite(vectors).all(axis=1)
        bad_desc = int((ok & ~finite).sum())
        ok &= finite
    if (bad_pose or bad_desc) and ok.any():  # none usable: the caller says it, in its error or warning
        what = [f"{bad_pose} with a pose that is not a finite rotation and position"] if bad_pose else []
        what += [f"{bad_desc} with a descriptor that is not finite"] if bad_desc else []
        log.warning("%s: camera %s: %d of %d map images skipped (%s)", path, ns, bad_pose + bad_desc, len(ok),
                    "; ".join(what))
    return ok


def parse_record(path: Path, parse: Callable[[bytes], T], topic: str, message: Any) -> T:
    """``parse(message.data)``; a record that does not parse names the map, topic and log time.

    Raises:
        MapError: the message's bytes are not the layout its channel holds.
    """
    try:
        return parse(message.data)
    except (ValueError, IndexError, struct.error, UnicodeDecodeError) as err:
        raise MapError(f"{path}: topic {topic}: record at log time {message.log_time} ns is damaged ({err})",
                       path=path, kind=KIND_CORRUPT) from err


class RecordSkips:
    """Per-image records (descriptor, pose, local features) that do not parse: skipped and
    counted per topic, said in one warning each (the image then lacks that record)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.skipped: Counter[str] = Counter()
        self._first: dict[str, str] = {}

    def parse(self, parse: Callable[[bytes], T], topic: str, message: Any) -> T | None:
        try:
            return parse_record(self.path, parse, topic, message)
        except MapError as err:
            self.skipped[topic] += 1
            self._first.setdefault(topic, err.message)
            return None

    def lines(self) -> list[str]:
        """One phrase per topic with damaged records."""
        return [f"{n} damaged records skipped (the first: {self._first[t].removeprefix(f'{self.path}: ')})"
                for t, n in sorted(self.skipped.items())]

    def report(self) -> None:
        for line in self.lines():
            log.warning("%s: %s", self.path, line)

