"""The descriptor method a describe or build-map run uses: built, fitted once on all the
inputs where it needs a fit, and sent to every worker as state bytes."""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from logloc.descriptors import DescriptorMethod, create_method, load_method, save_state
from logloc.errors import FleetError, LoglocError
from logloc.io.atomic import atomic_path
from logloc.io.files import file_stats
from logloc.io.log import PoseSpec, open_log
from logloc.stages.common import fit_method

log = logging.getLogger(__name__)


@dataclass
class MethodPayload:
    """A fitted method as every worker gets it: its state bytes (what pickles, to Ray
    actors), and in this process the method object itself, so a single-process run does not
    rebuild it."""

    state: bytes
    method: DescriptorMethod | None = None

    def get(self) -> DescriptorMethod:
        if self.method is None:
            self.method = load_method(self.state)
        return self.method

    def __getstate__(self) -> dict[str, Any]:
        return {"state": self.state, "method": None}


def hash_json(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _same_file(a: Path, b: Path) -> bool:
    return a == b or a.resolve() == b.resolve()


def fit_robustly(m: DescriptorMethod, logs: Sequence[Path], cameras: Sequence[str] | None, fit_images: int,
                 spec: PoseSpec) -> None:
    """Fit ``m`` on the logs merged, as a single-process run does, leaving out logs that
    fail (a fleet run: a bad log fails its own job, not the fit of all the others)."""
    good: list[Path] = []
    for p in logs:
        try:
            with open_log([p]) as lg:
                lg.select_cameras(cameras)
            good.append(p)
        except LoglocError as err:
            log.warning("%s: left out of the descriptor fit: %s", p, err)
    while good:
        try:
            with open_log(good) as lg:
                fit_method(m, lg, cameras, fit_images, spec)
            return
        except LoglocError as err:
            bad = [p for p in good if err.path is not None and _same_file(err.path, p)]
            if len(bad) != 1 or len(good) == 1:
                raise
            log.warning("%s: left out of the descriptor fit: %s", bad[0], err)
            good.remove(bad[0])
    raise FleetError(f"no readable log to fit descriptor method '{m.name}' on")


def prepare_method(method: str | DescriptorMethod, options: Mapping[str, Any] | None, inputs: Sequence[Path],
                   cameras: Sequence[str] | None, fit_images: int, spec: PoseSpec,
                   cache: Path | None = None, resume: bool = False) -> MethodPayload:
    """The method, fitted once on all inputs when it needs a fit. With ``cache`` (a fleet
    run's folder) the fit leaves out unreadable logs and its state is kept there for
    ``resume``."""
    m = method if isinstance(method, DescriptorMethod) else create_method(method, **dict(options or {}))
    if not m.needs_fit or m.fitted:
        return MethodPayload(save_state(m), m)
    if cache is None:
        with open_log(inputs) as lg:
            fit_method(m, lg, cameras, fit_images, spec)
        return MethodPayload(save_state(m), m)
    key = hash_json({
        "method": m.name, "options": m.options(), "cameras": list(cameras or []),
        "fit_images": fit_images, "pose": [spec.topic, spec.world_frame, spec.enabled],
        "logs": [[str(p.resolve()), file_stats(p)] for p in inputs if p.exists()],
    })
    path = cache / f"method-{key}.npz"
    if resume and path.is_file():
        with contextlib.suppress(LoglocError):
            state = path.read_bytes()
            fitted = load_method(state)
            log.info("resume: descriptor state from %s", path)
            return MethodPayload(state, fitted)
    fit_robustly(m, inputs, cameras, fit_images, spec)
    state = save_state(m)
    with atomic_path(path) as tmp:
        tmp.write_bytes(state)
    return MethodPayload(state, m)
