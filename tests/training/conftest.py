"""Small synthetic seasons logs shared by the training tests."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def synth_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    from logloc.synth import SynthConfig, generate

    out = tmp_path_factory.mktemp("synth")
    return list(generate(out, SynthConfig(frames=12, width=64, height=48,
                                          query_conditions=("sunny",))))
