"""Reading part files back and merging them: what every stage's ``merge`` is made of."""

from __future__ import annotations

import contextlib
import heapq
import itertools
from collections.abc import Iterator, Sequence
from pathlib import Path

from mcap.reader import make_reader

from logloc.errors import KIND_CORRUPT, LoglocError, UsageError
from logloc.io.atomic import atomic_path, is_stream, place
from logloc.io.mcap_out import McapOut
from logloc.io.posefile import pose_line_order

# Beyond this many part files, merge in rounds so that open files stay bounded.
MAX_OPEN_PARTS = 64

Msg = tuple[int, str, str, bytes]  # log_time_ns, topic, datatype, data


class PartError(LoglocError):
    """A part file of a run lacks what its stage wrote into it."""


def part_messages(path: Path) -> Iterator[Msg]:
    """Messages of a part file in file order (the order the stage wrote them)."""
    with path.open("rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            datatype = schema.name if schema is not None else ""
            yield message.log_time, channel.topic, datatype, bytes(message.data)


def part_metadata(path: Path, name: str, *, required: bool = True) -> dict[str, str]:
    """The metadata record ``name`` of a part file ({} when absent and not ``required``)."""
    with path.open("rb") as f:
        for m in make_reader(f).iter_metadata():
            if m.name == name:
                return dict(m.metadata)
    if required:
        raise PartError(f"{path}: part file has no '{name}' metadata record", path=path, kind=KIND_CORRUPT)
    return {}


def write_raw(mo: McapOut, msg: Msg) -> None:
    # McapOut registers schemas and channels the first time a topic is written, exactly as
    # the stages' typed writers do, so ids and order match a single-process output.
    log_time_ns, topic, datatype, data = msg
    mo.write_raw(topic, datatype, data, log_time_ns)


def merged_messages(parts: Sequence[Path], scratch: Path) -> Iterator[Msg]:
    """All parts' messages merged by log time; ties keep part order (as heapq.merge of logs)."""
    if len(parts) <= MAX_OPEN_PARTS:
        yield from heapq.merge(*(part_messages(p) for p in parts), key=lambda m: m[0])
        return
    # Merge groups of consecutive parts into intermediate files first: groups keep the
    # parts' order, so ties still resolve as one merge would.
    scratch.mkdir(parents=True, exist_ok=True)
    groups = [parts[i:i + MAX_OPEN_PARTS] for i in range(0, len(parts), MAX_OPEN_PARTS)]
    merged: list[Path] = []
    try:
        for n, group in enumerate(groups):
            target = scratch / f"merge-{len(parts)}-{n}.mcap"
            with McapOut(target) as mo:
                for msg in merged_messages(group, scratch):
                    write_raw(mo, msg)
            merged.append(target)
        yield from merged_messages(merged, scratch)
    finally:
        for p in merged:
            with contextlib.suppress(OSError):
                p.unlink()


def move_into_place(pairs: Sequence[tuple[Path, Path]]) -> None:
    """Rename temporary parts onto their targets, in order (the MCAP last, so that a pose
    file never stands next to no MCAP); a failed rename removes the targets renamed so far."""
    done: list[Path] = []
    try:
        for src, dst in pairs:
            place(src, dst)  # a device or FIFO output is streamed into, never replaced
            done.append(dst)
    except BaseException:
        for d in done:
            if not is_stream(d):  # what went into a device or pipe cannot be taken back
                with contextlib.suppress(OSError):
                    d.unlink()
        raise


def lines(path: Path) -> Iterator[str]:
    with path.open(encoding="utf-8") as f:
        for line in f:
            if line.strip():
                yield line.rstrip("\n")


def name_clash(name: str, first: str, second: str, where: Path) -> UsageError:
    """Two query images with one pose-file name ``name`` (same camera name and microsecond),
    from the logs ``first`` and ``second`` ("" where a part does not say)."""
    if first and second and first != second:
        return UsageError(f"{second}: image {name} has the name of one in {first} (same camera name "
                          "and microsecond): pose-file names would collide; give --name-by log")
    if first and first == second:
        return UsageError(f"{first}: two images within one microsecond have the name {name}: "
                          "pose-file names would collide")
    return UsageError(f"{where}: two query images have the name {name} (same camera name and "
                      "microsecond): pose-file names would collide; give --name-by log")


def write_merged_lines(target: Path, streams: Sequence[Iterator[str]], fmt: str,
                       labels: Sequence[str] = ()) -> None:
    """Merge sorted pose-line streams of several parts; two lines of one name (the same
    camera name and microsecond in two parts, whose logs ``labels`` names) are refused, as
    the single-process localize refuses them, and nothing is left behind."""
    tagged = [zip(s, itertools.repeat(i)) for i, s in enumerate(streams)]

    def label(i: int) -> str:
        return labels[i] if i < len(labels) else ""

    with atomic_path(target) as tmp, tmp.open("w", encoding="utf-8") as f:
        last: tuple[tuple[str, int], int] | None = None
        for line, i in heapq.merge(*tagged, key=lambda t: pose_line_order(fmt, t[0])):
            key = pose_line_order(fmt, line)
            if last is not None and key == last[0]:
                raise name_clash(line.split(maxsplit=1)[0], label(last[1]), label(i), target)
            last = (key, i)
            f.write(line + "\n")
