"""The DescriptorMethod base class, metric names and image checks shared by all methods."""

from __future__ import annotations

import abc
import hashlib
import inspect
import json
import logging
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from logloc.errors import DescriptorError

logger = logging.getLogger(__name__)

METRIC_L1 = "l1"
METRIC_L2 = "l2"
METRICS = (METRIC_L1, METRIC_L2)

_ID_HASH_CHARS = 10


def check_image(image: object, index: int = 0) -> NDArray[np.uint8]:
    """Return ``image`` if it is an (H, W, 3) uint8 RGB array, else raise DescriptorError.

    Args:
        image: the candidate image.
        index: its position in the batch, for the error message.

    Raises:
        DescriptorError: not an ndarray, not uint8, or not (H, W, 3) with H, W > 0.
    """
    if not isinstance(image, np.ndarray):
        raise DescriptorError(
            f"image {index} is a {type(image).__name__}, expected an (H, W, 3) uint8 numpy array"
        )
    if image.dtype != np.uint8:
        raise DescriptorError(
            f"image {index} has dtype {image.dtype} and shape {image.shape}, "
            "expected (H, W, 3) uint8"
        )
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] == 0 or image.shape[1] == 0:
        raise DescriptorError(f"image {index} has shape {image.shape}, expected (H, W, 3) uint8")
    return image


def hash_config(options: Mapping[str, Any], state: Mapping[str, NDArray[Any]]) -> str:
    """A short, stable hex digest of options and state arrays (dtype, shape and bytes)."""
    digest = hashlib.sha256()
    digest.update(json.dumps(dict(options), sort_keys=True, separators=(",", ":")).encode())
    for key in sorted(state):
        array = np.ascontiguousarray(state[key])
        digest.update(key.encode())
        digest.update(array.dtype.str.encode())
        digest.update(repr(array.shape).encode())
        digest.update(array.tobytes())
    return digest.hexdigest()[:_ID_HASH_CHARS]


@dataclass(frozen=True)
class MethodOption:
    """One constructor option of a descriptor method, as the CLI sets it (``--method-opt
    name=value``): its default and the first line of its ``Args:`` entry."""

    name: str
    default: Any
    help: str = ""

    def parse(self, text: str) -> Any:
        """``text`` as a value of this option's type (that of its default).

        Raises:
            DescriptorError: the text is not a value of that type.
        """
        d = self.default
        try:
            if isinstance(d, bool):
                if text.lower() in ("1", "true", "yes", "on"):
                    return True
                if text.lower() in ("0", "false", "no", "off"):
                    return False
                raise ValueError(text)
            if isinstance(d, int):
                return int(text)
            if isinstance(d, float):
                return float(text)
            if isinstance(d, (tuple, list)):
                kind = type(d[0]) if d else str
                return tuple(kind(v) for v in text.split(",") if v.strip())
        except ValueError:
            raise DescriptorError(
                f"method option {self.name}={text!r}: expected {type(d).__name__} like {self.show_default()}"
            ) from None
        if d is None and text.lower() in ("", "none"):
            return None
        return text

    def show_default(self) -> str:
        d = self.default
        if isinstance(d, (tuple, list)):
            return ",".join(str(v) for v in d)
        return "none" if d is None else str(d)


def _args_help(doc: str | None) -> dict[str, str]:
    """The first sentence of each ``name: text`` entry under a Google-style ``Args:`` heading."""
    entries: dict[str, list[str]] = {}
    if not doc:
        return {}
    lines = inspect.cleandoc(doc).splitlines()
    start = next((i for i, line in enumerate(lines) if line.strip() == "Args:"), None)
    if start is None:
        return {}
    current: list[str] | None = None
    for line in lines[start + 1:]:
        if line and not line.startswith(" "):
            break
        m = re.match(r"^ {4}(\w+)(?: \(.*?\))?: (.*)$", line)
        if m:
            current = entries[m.group(1)] = [m.group(2).strip()]
        elif current is not None and line.startswith(" " * 8):
            current.append(line.strip())
    out = {}
    for name, parts in entries.items():
        text = " ".join(parts)
        end = text.find(". ")
        out[name] = text if end < 0 else text[: end + 1]
    return out


class DescriptorMethod(abc.ABC):
    """A global descriptor: images in, one float32 vector per image out.

    What a method needs is declared on its class, so callers ask and never probe:

    - ``needs_fit``: it learns a state from the map's own images before it can describe
      (DenseVLAD's vocabulary and PCA); ``fit`` does it, ``fitted`` says whether it has.
    - ``needs_labels``: ``describe`` wants each image's semantic label image (or None where
      a log has none; the method then predicts them), as the hybrid descriptor does.
    - ``trained``: its weights come from training (``logloc train``), not from the images
      it describes; thumbnail and DenseVLAD are training-free, hybrid is trained.
    - ``option_specs()``: its constructor options with defaults and help, which the CLI
      lists in ``--help`` and sets with ``--method-opt name=value``.
    - ``version``: the version of its computation, raised whenever the same options and
      state give other descriptor values. Saved states carry it and ``load_method`` refuses
      another version, so a map's descriptors are never compared with ones computed
      differently; it enters ``method_id`` from version 2 on (version-1 ids are unchanged).

    Subclasses set ``name``, ``metric`` and those flags, implement ``dim``, ``options``
    and ``_describe_one`` and, when they need a fit, ``_fit``, ``get_state`` and
    ``set_state``. A method is rebuilt exactly from ``(name, options(), get_state())``.
    """

    name: ClassVar[str] = ""
    metric: ClassVar[str] = METRIC_L2
    needs_fit: ClassVar[bool] = False
    needs_labels: ClassVar[bool] = False
    trained: ClassVar[bool] = False
    version: ClassVar[int] = 1

    @classmethod
    def option_specs(cls) -> tuple[MethodOption, ...]:
        """The constructor's keyword options (with defaults), help from the class's ``Args:``."""
        helps = _args_help(cls.__doc__)
        out = []
        for p in inspect.signature(cls.__init__).parameters.values():
            if p.name == "self" or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                continue
            default = None if p.default is inspect.Parameter.empty else p.default
            out.append(MethodOption(p.name, default, helps.get(p.name, "")))
        return tuple(out)

    @classmethod
    def parse_options(cls, pairs: Iterable[str]) -> dict[str, Any]:
        """``name=value`` strings (``--method-opt``) as constructor keyword arguments.

        Raises:
            DescriptorError: not ``name=value``, an unknown name (the message lists the
                method's options), or a value of the wrong type.
        """
        specs = {o.name: o for o in cls.option_specs()}
        out: dict[str, Any] = {}
        for pair in pairs:
            key, sep, value = pair.partition("=")
            key = key.strip().replace("-", "_")
            if not sep or not key:
                raise DescriptorError(f"method option {pair!r}: expected name=value")
            if key not in specs:
                raise DescriptorError(
                    f"descriptor method '{cls.name}' has no option '{key}'; options: "
                    f"{', '.join(specs) or 'none'}"
                )
            out[key] = specs[key].parse(value.strip())
        return out

    @property
    @abc.abstractmethod
    def dim(self) -> int:
        """Length of one descriptor."""

    @abc.abstractmethod
    def options(self) -> dict[str, Any]:
        """JSON-serialisable constructor keyword arguments."""

    @abc.abstractmethod
    def _describe_one(self, image: NDArray[np.uint8]) -> NDArray[np.float32]:
        """Descriptor of one checked image, shape (dim,)."""

    @property
    def fitted(self) -> bool:
        """Whether ``describe`` can run (always true for methods that need no fit)."""
        return not self.needs_fit

    def fit(self, images: Iterable[NDArray[np.uint8]]) -> None:
        """Learn the method's state from ``images``; a no-op for methods that need none.

        Raises:
            DescriptorError: a bad image, or too few images to learn from.
        """
        if not self.needs_fit:
            return
        self._fit(images)

    def _fit(self, images: Iterable[NDArray[np.uint8]]) -> None:
        raise NotImplementedError

    def describe(
        self,
        images: Sequence[NDArray[np.uint8]],
        labels: Sequence[NDArray[np.uint8] | None] | None = None,
    ) -> NDArray[np.float32]:
        """Descriptors of a batch of images (sizes may differ), shape (B, dim), float32.

        ``labels`` (one label image or None per image) is read only by methods with
        ``needs_labels``; the others ignore it, so a caller may pass it to any method.

        Raises:
            DescriptorError: the method needs a fit and has none, or an image is not
                (H, W, 3) uint8.
        """
        if not self.fitted:
            raise DescriptorError(
                f"descriptor method '{self.name}' needs fit() (or a saved state) before describe()"
            )
        checked = [check_image(image, index) for index, image in enumerate(images)]
        out = np.empty((len(checked), self.dim), dtype=np.float32)
        for row, image in enumerate(checked):
            out[row] = self._describe_one(image)
        return out

    def get_state(self) -> dict[str, NDArray[Any]]:
        """Fitted state as named arrays (empty for methods that need no fit)."""
        return {}

    def set_state(self, state: Mapping[str, NDArray[Any]]) -> None:
        """Restore fitted state from ``get_state()`` output.

        Raises:
            DescriptorError: the state does not fit this method's options.
        """
        if state:
            raise DescriptorError(
                f"descriptor method '{self.name}' has no state, got keys {sorted(state)}"
            )

    @property
    def method_id(self) -> str:
        """Name plus a short hash of options, version (from 2 on) and state, e.g.
        ``densevlad@3fa2c1d09b``.

        Hashing a PCA projection costs hundreds of MB of reads, so the id is cached while
        the options and the (read-only) state arrays are the same objects.
        """
        options = self.options()
        if self.version != 1:
            options = {**options, "__version__": self.version}
        state = self.get_state()
        names = tuple(sorted(state))
        arrays = tuple(state[name] for name in names)
        options_key = json.dumps(options, sort_keys=True)
        cached = getattr(self, "_method_id_cache", None)
        if (
            cached is not None
            and cached[0] == options_key
            and cached[1] == names
            and len(cached[2]) == len(arrays)
            and all(old is new for old, new in zip(cached[2], arrays, strict=True))
        ):
            return str(cached[3])
        method_id = f"{self.name}@{hash_config(options, state)}"
        if all(not array.flags.writeable for array in arrays):
            # Holding the arrays keeps their identity from being reused by new objects.
            self._method_id_cache = (options_key, names, arrays, method_id)
        return method_id

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.options()!r}, fitted={self.fitted})"


def pairwise_distances(
    queries: NDArray[np.float32], references: NDArray[np.float32], metric: str
) -> NDArray[np.float32]:
    """(Q, R) distances between descriptor rows under ``metric`` ("l1" or "l2").

    Raises:
        DescriptorError: unknown metric or mismatched dimensions.
    """
    if metric not in METRICS:
        raise DescriptorError(f"unknown metric '{metric}'; choose one of: {', '.join(METRICS)}")
    if queries.ndim != 2 or references.ndim != 2 or queries.shape[1] != references.shape[1]:
        raise DescriptorError(
            f"descriptor shapes {queries.shape} and {references.shape} do not match"
        )
    q = queries.astype(np.float32, copy=False)
    r = references.astype(np.float32, copy=False)
    if metric == METRIC_L2:
        sq = (
            np.einsum("ij,ij->i", q, q)[:, None]
            - 2.0 * (q @ r.T)
            + np.einsum("ij,ij->i", r, r)[None, :]
        )
        return np.sqrt(np.maximum(sq, 0.0)).astype(np.float32)
    out = np.empty((q.shape[0], r.shape[0]), dtype=np.float32)
    # Row by row keeps memory at R x D instead of Q x R x D.
    for row in range(q.shape[0]):
        out[row] = np.abs(r - q[row]).sum(axis=1)
    return out
