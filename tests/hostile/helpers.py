"""Shared pieces of the hostile suite: hostile logs written by the real writers, and a CLI
runner that checks the contract every case must keep (exit code, one line, no traceback)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import pytest

from logloc.cli import main
from tests.logfactory import FrameSpec, LogSpec, simple_spec

GARBAGE = b"\xff\xd8\xff\xe0 this is not a jpeg at all " * 4


@dataclass
class Run:
    code: int
    out: str
    err: str

    @property
    def err_lines(self) -> list[str]:
        return [line for line in self.err.splitlines() if line.strip()]


def run_cli(capfd: pytest.CaptureFixture[str], *argv: str | Path) -> Run:
    """Run ``logloc -q ARGV`` in process; both Python and C-level output are captured."""
    capfd.readouterr()
    try:
        code = main(["-q", *map(str, argv)])
    except SystemExit as exit_:  # argparse's usage errors
        code = int(exit_.code or 0)
    out, err = capfd.readouterr()
    assert "Traceback" not in err, err
    return Run(code, out, err)


def assert_bad_input(run: Run, *needles: str) -> None:
    """Exit 2 with exactly one stderr line that says each needle (a path, the problem)."""
    assert run.code == 2, (run.code, run.err)
    assert len(run.err_lines) == 1, run.err
    for n in needles:
        assert n in run.err, (n, run.err)


def digest(paths: list[Path]) -> dict[str, str]:
    """sha256 of every file under the given paths: inputs must come out unchanged."""
    out: dict[str, str] = {}
    for p in paths:
        files = sorted(f for f in p.rglob("*") if f.is_file()) if p.is_dir() else [p]
        for f in files:
            out[str(f)] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


def leftovers(folder: Path, keep: set[str]) -> list[str]:
    """Names in ``folder`` other than ``keep`` (half outputs, temporaries)."""
    return sorted(p.name for p in folder.iterdir() if p.name not in keep)


def spec_with(n: int, bad: dict[int, bytes], **kw: object) -> LogSpec:
    """``simple_spec(n)`` with frame i's image message bytes replaced by ``bad[i]``."""
    spec = simple_spec(n, **kw)  # type: ignore[arg-type]
    spec.frames = [FrameSpec(f.stamp_ns, f.image, f.world_from_camera, payload=bad.get(i))
                   for i, f in enumerate(spec.frames)]
    return spec


def chunk_times(original: Path, offset: int, topic: str) -> set[int]:
    """Log times of ``topic``'s messages in the chunk at ``offset`` of an intact MCAP file,
    read with mcap's own reader: what damaging that chunk may cost, and nothing more."""
    from mcap.data_stream import ReadDataStream
    from mcap.reader import SeekingReader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    with original.open("rb") as f:
        summary = SeekingReader(f).get_summary()
        assert summary is not None
        ids = {c.id for c in summary.channels.values() if c.topic == topic}
        f.seek(offset + 9)
        chunk = Chunk.read(ReadDataStream(f))
    return {r.log_time for r in breakup_chunk(chunk) if isinstance(r, Message) and r.channel_id in ids}


def mcap_chunks(path: Path) -> list[tuple[int, int]]:
    """(offset, length) of every chunk record of an intact MCAP file, in file order."""
    from mcap.reader import SeekingReader

    with path.open("rb") as f:
        summary = SeekingReader(f).get_summary()
    assert summary is not None
    return [(c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes]


def write_ros2_mcap(path: Path, messages: list[tuple[str, str, int, object]]) -> Path:
    """(topic, type, log_time_ns, rosbags message) written as ROS 2 MCAP by mcap's Writer."""
    from mcap.writer import Writer

    from tests.logfactory import TS2

    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="logloc-tests")
        channels: dict[str, int] = {}
        for topic, typ, log_time, msg in messages:
            if topic not in channels:
                sid = w.register_schema(name=typ, encoding="ros2msg",
                                        data=TS2.generate_msgdef(typ, ros_version=2)[0].encode())
                channels[topic] = w.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)
            w.add_message(channels[topic], log_time=log_time, data=bytes(TS2.serialize_cdr(msg, typ)),
                          publish_time=log_time)
        w.finish()
    return path


def write_messages(folder: Path, fmt: str, spec: LogSpec, edit: object, name: str = "log") -> Path:
    """``spec``'s messages as ``edit(messages)`` changes them (doubled, reordered, dropped),
    written in ``fmt`` ('ros2-mcap', 'ros1-bag', 'rosbag2-db3') by the real writers."""
    from tests.logfactory import TS1, TS2, ros_messages

    folder.mkdir(parents=True, exist_ok=True)
    ros1 = fmt == "ros1-bag"
    messages = edit(ros_messages(spec, ros1))  # type: ignore[operator]
    if fmt == "ros2-mcap":
        return write_ros2_mcap(folder / f"{name}.mcap", messages)
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        path, ctx, ts = folder / f"{name}.bag", Writer1(folder / f"{name}.bag"), TS1
    else:
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        path, ctx, ts = folder / name, Writer2(folder / name, version=9, storage_plugin=StoragePlugin.SQLITE3), TS2
    with ctx as w:
        conns: dict[str, object] = {}
        for topic, typ, log_time, msg in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            data = ts.serialize_ros1(msg, typ) if ros1 else ts.serialize_cdr(msg, typ)
            w.write(conns[topic], log_time, bytes(data))  # type: ignore[arg-type]
    return path
