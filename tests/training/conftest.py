"""Small synthetic seasons logs shared by the training tests."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def synth_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    from logloc.synth import SynthConfig, generate

    out = tmp_path_factory.mktemp("synth")
    return list(generate(out, SynthConfig(frames=12, width=64, height=48,
                                          query_conditions=("sunny",))))


@pytest.fixture(autouse=True)
def _keep_torch_threads() -> Iterator[None]:
    """Tests that pin torch to one thread (for bit-exact comparisons) leave it as it was."""
    import torch

    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)
