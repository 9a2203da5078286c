"""Checkpoints: round trip, the hash tracks the weights, damage is detected."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from logloc.errors import DescriptorError
from logloc.models.hybrid import HybridConfig, HybridNet
from logloc.training.checkpoint import (
    load_checkpoint,
    make_checkpoint,
    save_checkpoint,
    weights_hash,
)

SMALL = HybridConfig(width=32, height=24, trunk_width=4)


def test_round_trip_and_hash(tmp_path: Path) -> None:
    torch.manual_seed(0)
    net = HybridNet(SMALL)
    ckpt = make_checkpoint(net, epoch=3, history=[{"epoch": 3}])
    save_checkpoint(tmp_path / "m.pt", ckpt)
    back = load_checkpoint(tmp_path / "m.pt")
    assert back.hash == ckpt.hash and back.epoch == 3 and back.config == SMALL
    rebuilt = back.build()
    x, lab = torch.randn(1, 3, 24, 32), torch.randint(0, 12, (1, 24, 32))
    with torch.no_grad():
        assert torch.allclose(rebuilt(x, lab), net.eval()(x, lab))
    changed = dict(ckpt.state_dict)
    changed["head.fc2.bias"] = changed["head.fc2.bias"] + 1e-3
    assert weights_hash(SMALL, changed) != ckpt.hash
    assert weights_hash(HybridConfig(width=32, height=24, trunk_width=4, lambda1=0.4),
                        ckpt.state_dict) != ckpt.hash


def test_damaged_or_foreign_files_are_refused(tmp_path: Path) -> None:
    ckpt = make_checkpoint(HybridNet(SMALL))
    ckpt.state_dict["head.fc2.bias"] += 1.0  # weights no longer match the stored hash
    save_checkpoint(tmp_path / "bad.pt", ckpt)
    with pytest.raises(DescriptorError, match="does not match"):
        load_checkpoint(tmp_path / "bad.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(DescriptorError, match=r"junk\.pt"):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save({"features.0.weight": torch.zeros(1)}, tmp_path / "vgg.pt")
    with pytest.raises(DescriptorError, match="not a logloc hybrid checkpoint"):
        load_checkpoint(tmp_path / "vgg.pt")
    with pytest.raises(DescriptorError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
