"""Registry of descriptor methods by name, and (de)serialisation of a method's state."""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from logloc.errors import KIND_MISMATCH, DescriptorError

from .base import DescriptorMethod

_METHODS: dict[str, type[DescriptorMethod]] = {}

# The npz key that holds the JSON header; state keys may not use it.
_HEADER_KEY = "__logloc_header__"
_FORMAT_VERSION = 1

MethodT = TypeVar("MethodT", bound=type[DescriptorMethod])


def register(name: str) -> Callable[[MethodT], MethodT]:
    """Class decorator that registers a DescriptorMethod subclass under ``name``."""

    def decorate(cls: MethodT) -> MethodT:
        if name in _METHODS and _METHODS[name] is not cls:
            raise ValueError(f"descriptor method '{name}' is already registered")
        cls.name = name
        _METHODS[name] = cls
        return cls

    return decorate


def available_methods() -> list[str]:
    """Names of the registered methods, sorted."""
    return sorted(_METHODS)


def method_class(name: str) -> type[DescriptorMethod]:
    """The class registered as ``name`` (its declared needs and options, before building one).

    Raises:
        DescriptorError: the name is unknown (the message lists the choices).
    """
    cls = _METHODS.get(name)
    if cls is None:
        raise DescriptorError(
            f"unknown descriptor method '{name}'; choose one of: {', '.join(available_methods())}"
        )
    return cls


def create_method(name: str, **options: Any) -> DescriptorMethod:
    """A new, unfitted method ``name`` built with ``options``.

    Raises:
        DescriptorError: the name is unknown (the message lists the choices) or an
            option is unknown or out of range.
    """
    cls = method_class(name)
    try:
        return cls(**options)
    except TypeError as err:
        raise DescriptorError(f"bad options for descriptor method '{name}': {err}") from err


def method_from_state(
    name: str, options: Mapping[str, Any], state: Mapping[str, NDArray[Any]]
) -> DescriptorMethod:
    """Rebuild a method exactly from its name, ``options()`` and ``get_state()``.

    Raises:
        DescriptorError: unknown name, bad options, or a state that does not fit.
    """
    method = create_method(name, **dict(options))
    method.set_state(state)
    return method


def save_state(method: DescriptorMethod) -> bytes:
    """Serialise ``method`` (name, options, state) as npz bytes with a JSON header."""
    state = method.get_state()
    if _HEADER_KEY in state:
        raise DescriptorError(f"descriptor state may not use the key {_HEADER_KEY!r}")
    header: dict[str, Any] = {"format": _FORMAT_VERSION, "name": method.name, "options": method.options()}
    if method.version != 1:
        # Version-1 states stay byte for byte what they were (maps already written, golden files).
        header["version"] = method.version
    header_bytes = np.frombuffer(json.dumps(header, sort_keys=True).encode(), dtype=np.uint8)
    buffer = io.BytesIO()
    np.savez(buffer, allow_pickle=False, **{_HEADER_KEY: header_bytes}, **state)
    return buffer.getvalue()


def load_method(data: bytes) -> DescriptorMethod:
    """Rebuild a method from ``save_state`` bytes.

    Raises:
        DescriptorError: the bytes are not a saved descriptor state.
    """
    try:
        loaded = np.load(io.BytesIO(data), allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise DescriptorError("descriptor state is a single array, not an npz archive")
        with loaded as archive:
            arrays = {key: archive[key] for key in archive.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise DescriptorError(f"descriptor state is not a readable npz archive: {err}") from err
    header_array = arrays.pop(_HEADER_KEY, None)
    if header_array is None:
        raise DescriptorError("descriptor state has no logloc header")
    try:
        header = json.loads(header_array.tobytes().decode())
        name = header["name"]
        options = header["options"]
    except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as err:
        raise DescriptorError(f"descriptor state header is malformed: {err}") from err
    if header.get("format") != _FORMAT_VERSION:
        raise DescriptorError(
            f"descriptor state format {header.get('format')!r} is not supported "
            f"(expected {_FORMAT_VERSION})"
        )
    if not isinstance(name, str) or not isinstance(options, dict):
        raise DescriptorError("descriptor state header has no method name and options")
    check_version(name, header.get("version", 1))
    return method_from_state(name, options, arrays)


def check_version(name: str, saved: object) -> None:
    """Refuse a state saved by another version of method ``name``'s computation.

    States saved before versions were recorded are version 1.

    Raises:
        DescriptorError: unknown method, or ``saved`` is not the registered class's version.
    """
    cls = method_class(name)
    if saved != cls.version:
        raise DescriptorError(
            f"descriptor state is {name} version {saved}; this logloc computes {name} "
            f"version {cls.version}, whose descriptors differ: rebuild the map with this "
            "logloc (logloc build-map)",
            kind=KIND_MISMATCH,
        )
