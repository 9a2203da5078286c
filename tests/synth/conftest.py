"""Shared fixtures for the synthetic-world tests: one world, built once per session."""

from __future__ import annotations

import pytest

from logloc.synth import World, build_world


@pytest.fixture(scope="session")
def world() -> World:
    return build_world(0)
