"""The hard-negative embedding cache on executors: shards, sessions, and train's --executor."""

from __future__ import annotations

from collections.abc import Generator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from logloc.distributed import LocalExecutor, Outcome, SharedTaskFn
from logloc.distributed.local import LocalSession
from logloc.errors import UsageError
from logloc.models.hybrid import HybridNet
from logloc.training.checkpoint import load_checkpoint
from logloc.training.config import TrainConfig
from logloc.training.loop import PoolEmbedder, embed_pool, pool_shards, train
from logloc.training.mining import FramePool
from tests.training.test_train import TINY, tiny_route

CPU = torch.device("cpu")


@pytest.fixture(scope="module")
def pool() -> FramePool:
    return FramePool([tiny_route(80)])  # 160 frames: shards of 64, 64 and 32


def _model(seed: int = 0) -> HybridNet:
    torch.manual_seed(seed)
    return HybridNet(TINY)


def _perturb(model: HybridNet) -> None:
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))


def _config(**over: Any) -> TrainConfig:
    return TrainConfig(model=TINY, epochs=1, tuples_per_epoch=6, batch_tuples=2, num_negatives=2,
                       neg_pool=20, val_fraction=0.25, refresh_every=1, **over)


def test_pool_shards() -> None:
    assert pool_shards(160, 64) == [(0, 64), (64, 128), (128, 160)]
    assert pool_shards(64, 256) == [(0, 64)]
    with pytest.raises(UsageError, match="multiple of 64"):
        pool_shards(160, 100)


def test_sharded_embedding_equals_one_pass(pool: FramePool) -> None:
    torch.set_num_threads(1)
    model = _model().train()
    one_pass = embed_pool(model, pool, CPU, index=np.arange(len(pool)))
    assert model.training  # left as it was
    assert np.array_equal(embed_pool(model, pool, CPU), one_pass)
    with PoolEmbedder(LocalExecutor(), pool, TINY, shard_frames=64) as embedder:
        assert len(embedder.shards) == 3
        assert np.array_equal(embedder.embed(model), one_pass)
        _perturb(model)  # the next refresh ships the new weights
        changed = embed_pool(model, pool, CPU)
        assert not np.allclose(changed, one_pass)
        assert np.array_equal(embedder.embed(model), changed)


class _FailingSession(LocalSession):
    """A local session whose second job comes back failed, as from a dead Ray actor."""

    def map(
        self, task: SharedTaskFn, jobs: Sequence[Any], shared: Any = None
    ) -> Generator[Outcome, None, None]:
        for outcome in super().map(task, jobs, shared):
            yield Outcome(1, error="ray worker failed: actor died") if outcome.index == 1 else outcome


class _FailingExecutor(LocalExecutor):
    def session(self, setup: Any, payload: Any) -> LocalSession:
        return _FailingSession(setup, payload)


def test_failed_shard_raises(pool: FramePool) -> None:
    with (PoolEmbedder(_FailingExecutor(), pool, TINY, shard_frames=64) as embedder,
          pytest.raises(RuntimeError, match=r"frames 64-127 of 160 on the local executor "
                                            r"failed: ray worker failed: actor died")):
        embedder.embed(_model())


def test_train_with_local_executor_equals_default(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    default = train([], tmp_path / "a.pt", _config(), traversals=[tiny_route()])
    explicit = train([], tmp_path / "b.pt", _config(), traversals=[tiny_route()],
                     executor=LocalExecutor())
    assert explicit.history[0]["loss"] == default.history[0]["loss"]
    assert explicit.history[0]["val_recall_at_1"] == default.history[0]["val_recall_at_1"]
    assert explicit.checkpoint.hash == default.checkpoint.hash
    a, b = load_checkpoint(tmp_path / "a.pt"), load_checkpoint(tmp_path / "b.pt")
    assert all(torch.equal(a.state_dict[k], b.state_dict[k]) for k in a.state_dict)


def test_address_needs_ray(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="--address names a Ray cluster"):
        train([], tmp_path / "m.pt", _config(), traversals=[tiny_route()], address="auto")
    with pytest.raises(UsageError, match="unknown executor 'spark'"):
        train([], tmp_path / "m.pt", _config(), traversals=[tiny_route()], executor="spark")


def test_ray_embeddings_match_local(ray_session: Any, pool: FramePool) -> None:
    from logloc.distributed.ray_executor import RayExecutor

    torch.set_num_threads(1)
    model = _model()
    ex = RayExecutor(num_workers=2)
    with PoolEmbedder(ex, pool, TINY, shard_frames=64) as embedder:
        pairs = [(embedder.embed(model), embed_pool(model, pool, CPU))]
        _perturb(model)
        pairs.append((embedder.embed(model), embed_pool(model, pool, CPU)))
    ex.close()
    assert ray_session.is_initialized()  # a Ray it did not start is left running
    for got, ref in pairs:
        assert np.allclose(got, ref, atol=1e-5), float(np.abs(got - ref).max())
    assert not np.allclose(pairs[0][1], pairs[1][1])


def test_cli_train_on_ray(ray_session: Any, synth_logs: list[Path], tmp_path: Path,
                          capsys: pytest.CaptureFixture[str]) -> None:
    from logloc.cli import main

    out = tmp_path / "model.pt"
    rc = main(["-v", "train", *map(str, synth_logs), "-o", str(out), "--epochs", "1",
               "--tuples-per-epoch", "4", "--batch", "2", "--negatives", "2", "--size", "32x24",
               "--semantic-source", "labels", "--threads", "1", "--executor", "ray"])
    assert rc == 0
    assert "embedding cache: 1 shards on the ray executor" in capsys.readouterr().err
    ckpt = load_checkpoint(out)
    assert ckpt.epoch == 1 and len(ckpt.history) == 1
    assert ray_session.is_initialized()
    assert main(["-q", "train", str(synth_logs[0]), "-o", str(tmp_path / "x.pt"),
                 "--executor", "local", "--address", "auto"]) == 2
