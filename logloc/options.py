"""A config field as the one declaration of an option: its default, help and CLI flag.

Each field of a command's frozen config (the stages' DescribeConfig, BuildMapConfig,
LocalizeConfig, SegmentConfig and EvaluateConfig; training's SegTrainConfig and SegTrainData)
is declared with ``option(...)`` (a ``--flag`` of the command) or ``internal(...)`` (Python API
only, with the reason), so the Python API (logloc.pipeline, logloc.fleet, logloc.run, which
build the config from keywords) and the CLI (logloc.cli_options reads this metadata to add the
argparse arguments and to build the config back from them) share one default. A field's help
may name ``{methods}`` (the descriptor methods, filled in by the CLI). It imports nothing of
logloc, so every layer's configs and the CLI's parser can use it at no cost.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable
from typing import Any

__all__ = ["CAMERA_HELP", "CLI", "STRICT_HELP", "cameras_option", "distance", "internal", "method_options_option", "option", "positive_int"]

CLI = "logloc.cli"  # the metadata key: a dict for a flag, None for a Python-only field
STRICT_HELP = "fail on the first damaged image instead of skipping and counting it"
CAMERA_HELP = "camera name, namespace or topic (repeatable)"


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def distance(text: str) -> float:
    """argparse type: a finite distance >= 0 (m)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be a finite distance >= 0 (m), got {text}")
    return value


def option(default: Any = dataclasses.MISSING, flag: str = "", help: str = "", *,
           factory: Callable[[], Any] | None = None, type: Callable[[str], Any] | None = None,
           choices: tuple[str, ...] | list[str] | None = None, metavar: str | None = None,
           action: str | None = None, dest: str | None = None, exclusive: str | None = None,
           built: str | None = None, extra: tuple[dict[str, Any], ...] = ()) -> Any:
    """A config field that the stage's command sets with ``flag``.

    ``type`` defaults to the default's (int, float; a bool False is a switch); ``action``
    ``append`` gathers a repeatable flag into a tuple (None when not given); ``exclusive``
    names a group of flags of which one may be given; a field without a default is a
    required flag. ``built``: the command builds the value from the flag's text (and the
    inputs; logloc.cli_options.BUILDERS), e.g. ``--camera-map front=cam0`` checked against the
    logs; ``extra``: more flags that builder reads (``{"flag": ..., argparse keywords}``).
    """
    meta = {"flag": flag, "help": help, "type": type, "choices": list(choices) if choices else None,
            "metavar": metavar, "action": action, "dest": dest, "exclusive": exclusive, "built": built,
            "extra": extra}
    metadata = {CLI: {k: v for k, v in meta.items() if v is not None}}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def internal(default: Any = dataclasses.MISSING, why: str = "", *,
             factory: Callable[[], Any] | None = None, built: str | None = None) -> Any:
    """A config field the CLI has no flag for (``why`` says why: a Python object, a tuning
    knob, a value the command derives; ``built``: the command's builder that derives it)."""
    metadata: dict[str, Any] = {CLI: None, "why": why}
    if built is not None:
        metadata["built"] = built
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def cameras_option(help: str = CAMERA_HELP) -> Any:
    """``cameras``: ``--camera`` (repeatable); None (every camera) when not given."""
    return option(None, "--camera", help, action="append", dest="camera")


def method_options_option() -> Any:
    """``method_options`` of describe and build-map: ``--method-opt NAME=VALUE`` (typed by
    the method's declared options) and ``--weights``."""
    return option(factory=dict, flag="--method-opt", help="set an option of the descriptor method, e.g. "
                  "pca_dim=256 (listed below)", action="append", metavar="NAME=VALUE", dest="method_opt",
                  built="method_options", extra=({"flag": "--weights", "default": None, "help": "model file "
                                                  "for a trained method (hybrid); default: the shipped one"},))
