"""Pairing cameras across robots: ``--camera-map QUERY=MAP`` and the one-camera-map rule.

Fleets mix robots whose topics name the same kind of camera differently (``cam0`` on one,
``front`` on another). ``localize --camera-map front=cam0`` queries the map camera ``cam0``
with the images of query camera ``front``; ``build-map --camera-map front=cam0`` writes the
images of ``front`` into the map camera ``cam0``, so several robots make one map camera.
Without a pairing, a query camera uses the map camera of the same name, and a map with
exactly one camera serves every query camera (said once on stderr).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from logloc.errors import MapError, UsageError
from logloc.io.log import open_log

log = logging.getLogger(__name__)

_NAME_RE = re.compile(r"^[^\s=,]+$")


def parse_camera_map(pairs: Iterable[str] | None) -> dict[str, str]:
    """``["front=cam0", ...]`` as ``{"front": "cam0"}``.

    Raises:
        UsageError: a pair that is not ``QUERY=MAP``, or one camera paired twice.
    """
    out: dict[str, str] = {}
    for pair in pairs or ():
        src, sep, dst = pair.partition("=")
        src, dst = src.strip(), dst.strip()
        if not sep or not _NAME_RE.match(src) or not _NAME_RE.match(dst):
            raise UsageError(f"--camera-map {pair!r}: expected CAMERA=MAP_CAMERA, e.g. front=cam0")
        if src in out and out[src] != dst:
            raise UsageError(f"--camera-map: camera '{src}' is paired with both '{out[src]}' and '{dst}'")
        out[src] = dst
    return out


def check_sources(camera_map: Mapping[str, str], cameras: Sequence[tuple[str, str, str]], where: str,
                  *, strict: bool = True) -> None:
    """A pairing whose left side is none of the logs' cameras (name, namespace, topic) is
    refused (``strict``) or, for one log of several (a fleet job), only logged."""
    known = {v for c in cameras for v in c}
    unknown = [k for k in camera_map if k not in known]
    if unknown:
        names = ", ".join(c[0] for c in cameras) or "none"
        msg = f"{where}: --camera-map names camera '{unknown[0]}', which is not in the logs (cameras: {names})"
        if strict:
            raise UsageError(msg)
        log.debug(msg)


def check_logs(logs: Sequence[object], camera_map: Mapping[str, str]) -> None:
    """Refuse a pairing that names no camera of any of the logs (before a fleet splits them).

    Raises:
        UsageError: a pairing names no camera of the logs.
        LogReadError: a log cannot be read.
    """
    if not camera_map:
        return


    cams: list[tuple[str, str, str]] = []
    for p in logs:
        with open_log([Path(str(p))]) as lg:
            cams += [(c.name, c.namespace, c.topic) for c in lg.cameras(probe_size=False)]
    check_sources(camera_map, cams, ", ".join(map(str, logs)) if len(logs) == 1 else "the logs")


def _lookup(camera_map: Mapping[str, str], camera: tuple[str, str, str]) -> str | None:
    for key in camera:  # name, namespace, topic
        if key in camera_map:
            return camera_map[key]
    return None


def map_camera_for_queries(
    query_cameras: Sequence[tuple[str, str, str]],
    map_cameras: Sequence[str],
    camera_map: Mapping[str, str],
    map_path: object,
    said: set[object] | None = None,
) -> dict[str, str]:
    """The map camera each query camera (name, namespace, topic) is matched against.

    A pairing wins; else the map camera of the same name; else, when the map has exactly
    one camera, that one (logged as a warning, so it shows on stderr; once per ``said`` set,
    a run's ``logloc.stages.RunContext.said``, so a fleet worker's jobs share the note).

    Raises:
        UsageError: a pairing names no query camera.
        MapError: a pairing names no map camera, or a query camera has no map camera.
    """
    check_sources(camera_map, query_cameras, "query logs", strict=False)  # a fleet job sees one log
    choices = ", ".join(sorted(map_cameras)) or "none"
    out: dict[str, str] = {}
    served: list[str] = []
    for cam in query_cameras:
        name = cam[0]
        paired = _lookup(camera_map, cam)
        if paired is not None:
            if paired not in map_cameras:
                raise MapError(f"{map_path}: --camera-map {name}={paired}: the map has no camera '{paired}' "
                               f"(map cameras: {choices})")
            out[name] = paired
        elif name in map_cameras:
            out[name] = name
        elif len(map_cameras) == 1:
            out[name] = map_cameras[0]
            served.append(name)
        else:
            raise MapError(f"{map_path}: query camera '{name}' is missing from the map (map cameras: {choices}); "
                           f"pair it with --camera-map {name}=MAP_CAMERA")
    note = (str(map_path), map_cameras[0] if map_cameras else "", tuple(served))
    if served and (said is None or note not in said):
        if said is not None:
            said.add(note)
        log.warning("%s: the map's only camera '%s' serves query camera%s %s", map_path, map_cameras[0],
                    "s" if len(served) > 1 else "", ", ".join(f"'{s}'" for s in served))
    return out


def merged_camera(camera_map: Mapping[str, str], camera: tuple[str, str, str]) -> str:
    """The map camera build-map writes a log camera's images into (its own name by default)."""
    return _lookup(camera_map, camera) or camera[0]
