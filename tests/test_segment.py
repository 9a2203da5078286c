"""logloc segment / train-seg: semantic channels in a new MCAP, CLI exit codes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from logloc.cli import main
from logloc.io.log import open_log
from logloc.models.segmentation import PSPNet, Segmenter, load_segmenter, preset
from logloc.segment import segment
from logloc.synth import CLASSES, PALETTE, SynthConfig, generate


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    out = tmp_path_factory.mktemp("segment")
    return generate(out, SynthConfig(frames=5, width=96, height=72, query_conditions=("night",)))


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    seg = Segmenter(PSPNet(preset("cpu", len(CLASSES))), CLASSES, PALETTE, (48, 32))
    return seg.save(tmp_path_factory.mktemp("ckpt") / "tiny.pt")


def _read(path: Path) -> dict[str, list[tuple[int, object]]]:
    out: dict[str, list[tuple[int, object]]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((message.log_time, msg))
    return out


def test_segment_writes_class_ids_and_colours(logs: list[Path], tiny_checkpoint: Path, tmp_path: Path) -> None:
    out = tmp_path / "sem.mcap"
    summary = segment([logs[1]], out, checkpoint=tiny_checkpoint)
    assert summary.frames == {"cam0": 5}
    with open_log([logs[1]]) as lg:
        frames = list(lg.frames())
    seg = load_segmenter(tiny_checkpoint)
    topics = _read(out)
    ids, colours = topics["/cam0/logloc/semantic"], topics["/cam0/logloc/semantic_colour"]
    assert len(ids) == len(colours) == 5
    for f, (t_ids, m_ids), (t_col, m_col) in zip(frames, ids, colours, strict=True):
        assert t_ids == t_col == f.log_time_ns
        assert m_ids.header.stamp.sec * 10**9 + m_ids.header.stamp.nanosec == f.stamp_ns
        assert (m_ids.encoding, m_col.encoding) == ("mono8", "rgb8")
        assert (m_ids.height, m_ids.width) == (72, 96)
        lab = np.frombuffer(bytes(m_ids.data), np.uint8).reshape(72, 96)
        assert np.array_equal(lab, seg([f.image])[0])
        rgb = np.frombuffer(bytes(m_col.data), np.uint8).reshape(72, 96, 3)
        assert np.array_equal(rgb, seg.colorize(lab))
    with open(out, "rb") as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    assert json.loads(meta["logloc.segment"]["classes"]) == list(CLASSES)
    assert meta["logloc.segment"]["checkpoint_id"] == seg.checkpoint_id


def test_segment_output_is_not_a_camera(logs: list[Path], tiny_checkpoint: Path, tmp_path: Path) -> None:
    out = tmp_path / "sem.mcap"
    segment([logs[0]], out, checkpoint=tiny_checkpoint, colour=False)
    assert "/cam0/logloc/semantic_colour" not in _read(out)
    with open_log([logs[0], out]) as lg:
        assert [c.topic for c in lg.cameras()] == ["/cam0/image_raw/compressed"]


def test_cli_segment_and_errors(logs: list[Path], tiny_checkpoint: Path, tmp_path: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli.mcap"
    assert main(["segment", str(logs[0]), "-o", str(out), "--checkpoint", str(tiny_checkpoint)]) == 0
    assert out.is_file() and "segmented cam0: 5" in capsys.readouterr().out
    assert main(["segment", str(logs[0]), "-o", str(logs[0])]) == 2
    assert "overwrite an input" in capsys.readouterr().err
    missing = tmp_path / "missing.mcap"
    assert main(["segment", str(logs[0]), "-o", str(missing), "--checkpoint", str(tmp_path / "no.pt")]) == 2
    assert "does not exist" in capsys.readouterr().err and not missing.exists()


def test_cli_train_seg(logs: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "seg.pt"
    code = main(["-q", "train-seg", *map(str, logs), "-o", str(out), "--steps", "2", "--size", "48x32",
                 "--batch", "2", "--pairs", "1", "--label-log", str(logs[0])])
    assert code == 0 and load_segmenter(out).input_size == (48, 32)
    assert "2 steps on 5 labelled images" in capsys.readouterr().out
    assert main(["train-seg", str(logs[0]), "-o", str(out), "--size", "big"]) == 2
    assert "--size must be WxH" in capsys.readouterr().err


def test_real_logs_default_to_the_camvid_segmenter_synthetic_ones_to_synth(
        logs: list[Path], tmp_path: Path) -> None:
    from logloc.models.segmentation import shipped_segmenter
    from logloc.models.segmentation.camvid import CAMVID_CLASSES, CAMVID_PALETTE
    from tests.logfactory import simple_spec, write_log

    real = write_log(tmp_path, "ros2-mcap", simple_spec(3))
    out = tmp_path / "real_sem.mcap"
    segment([real], out, threads=1)
    with open(out, "rb") as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}["logloc.segment"]
    cam = shipped_segmenter("camvid")
    assert json.loads(meta["classes"]) == list(CAMVID_CLASSES)
    assert json.loads(meta["palette"]) == [list(c) for c in CAMVID_PALETTE]
    assert meta["checkpoint_id"] == cam.checkpoint_id
    with open_log([real]) as lg:
        frame = next(iter(lg.frames()))
    colours = _read(out)["/cam0/logloc/semantic_colour"]
    rgb = np.frombuffer(bytes(colours[0][1].data), np.uint8).reshape(48, 64, 3)
    assert np.array_equal(rgb, cam.colorize(cam([frame.image])[0]))
    synth_out = tmp_path / "synth_sem.mcap"
    segment([logs[0]], synth_out, threads=1, colour=False)
    with open(synth_out, "rb") as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}["logloc.segment"]
    assert json.loads(meta["classes"]) == list(CLASSES)
