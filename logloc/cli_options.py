"""A command's options generated from its config dataclass (declared with logloc.options):
``add_config_options`` adds one argparse argument per declared field, ``config_from_args``
builds the config back from the parsed namespace, so the CLI's defaults are the config's."""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable, Collection, Mapping, Sequence
from typing import Any

from logloc.cli_common import Parser, camera_map, method_options
from logloc.options import CLI

# logloc.stages (the stages' configs, config_of) is imported in the functions on purpose: its
# package imports every stage module, which a command that is not a stage command (and
# `logloc help`) never needs (see defer_config_options).


def _log_names(args: argparse.Namespace, inputs: Sequence[str]) -> dict[str, str]:
    from logloc.io.posefile import log_ids  # deferred: the readers (logloc.cli_common)

    return log_ids(inputs) if args.name_by == "log" else {}  # the ids of all query logs (a fleet job sees one)


# How a command builds a field declared ``built=NAME`` from the flags' text and the inputs.
BUILDERS: dict[str, Callable[[argparse.Namespace, Sequence[str]], Any]] = {
    "method_options": lambda args, inputs: method_options(args) or {},
    "camera_map": lambda args, inputs: camera_map(args, inputs),
    "log_names": _log_names,
    "retrieval_poses": lambda args, inputs: args.retrieval_poses is not None,
    "name_by": lambda args, inputs: None if args.name_by in (None, "auto") else args.name_by,  # auto: detected
}


def field_default(f: dataclasses.Field[Any]) -> Any:
    """The field's default (its factory's value), or dataclasses.MISSING."""
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return f.default


def declared(cls: type[Any]) -> list[tuple[dataclasses.Field[Any], dict[str, Any] | None]]:
    """Each field of the config ``cls`` with its flag declaration (None: Python API only);
    a field declared with neither option() nor internal() is a bug, said here."""
    out = []
    for f in dataclasses.fields(cls):
        if CLI not in f.metadata:
            raise TypeError(f"{cls.__name__}.{f.name}: declare it with logloc.options.option() or internal()")
        out.append((f, f.metadata[CLI]))
    return out


def _flag_name(flags: str) -> str:
    long = [f for f in flags.split() if f.startswith("--")]
    return (long or flags.split())[0].lstrip("-").replace("-", "_").upper()


def _kwargs(f: dataclasses.Field[Any], spec: Mapping[str, Any], fill: Mapping[str, str]) -> dict[str, Any]:
    default = field_default(f)
    help_text = str(spec.get("help", ""))
    for key, text in fill.items():
        help_text = help_text.replace("{" + key + "}", text)
    kw: dict[str, Any] = {"dest": spec.get("dest", f.name), "help": help_text}
    action = spec.get("action")
    if action is None and isinstance(default, bool) and "built" not in spec:
        action = "store_false" if default else "store_true"
    if action is not None:
        kw["action"] = action
    if action not in ("store_true", "store_false"):
        typ = spec.get("type")
        if typ is None and type(default) in (int, float):
            typ = type(default)
        if typ is not None:
            kw["type"] = typ
        if "choices" in spec:
            kw["choices"] = spec["choices"]
        if "metavar" in spec or "choices" not in spec:  # argparse's own for the flag's name (--map: MAP)
            kw["metavar"] = spec.get("metavar", _flag_name(spec["flag"]))
    if default is dataclasses.MISSING:
        kw["required"] = True
    elif "built" in spec or action == "append":
        kw["default"] = None  # the flag's text, not the config's value: the command builds that
    else:
        kw["default"] = default
    return kw


def add_config_options(p: argparse.ArgumentParser, cls: type[Any], *, fill: Mapping[str, str] | None = None,
                       only: Collection[str] | None = None) -> None:
    """Add ``cls``'s flags to ``p``, in field order (``fill``: text for ``{name}`` in helps;
    ``only``: these fields' flags, for a command that sets the others itself)."""
    groups: dict[str, Any] = {}
    for f, spec in declared(cls):
        if spec is None or (only is not None and f.name not in only):
            continue
        target: Any = p
        if "exclusive" in spec:
            if spec["exclusive"] not in groups:
                groups[spec["exclusive"]] = p.add_mutually_exclusive_group()
            target = groups[spec["exclusive"]]
        target.add_argument(*str(spec["flag"]).split(), **_kwargs(f, spec, fill or {}))
        for extra in spec.get("extra", ()):
            kw = {k: v for k, v in extra.items() if k != "flag"}
            target.add_argument(*str(extra["flag"]).split(), **kw)


def defer_config_options(p: Parser, config: str, *, fill: Callable[[], Mapping[str, str]] | None = None,
                         only: Collection[str] | None = None) -> None:
    """``add_config_options`` for the config class named ``config`` (of logloc.stages) when
    ``p`` is first parsed or shown (``fill`` then gives the texts for the helps)."""

    def add(parser: argparse.ArgumentParser) -> None:
        import logloc.stages  # deferred: the stage modules and their libraries

        add_config_options(parser, getattr(logloc.stages, config), fill=fill() if fill else None, only=only)

    p.defer(add)


def config_from_args(cls: type[Any], args: argparse.Namespace, inputs: Sequence[str], *,
                     only: Collection[str] | None = None, **given: Any) -> Any:
    """The config ``cls`` from the namespace ``add_config_options`` parsed into (``given``:
    fields the command sets itself; ``only`` as there, the other fields keep their defaults);
    a repeatable flag not given keeps the field's default."""
    from logloc.stages.base import config_of  # deferred: the stages (see the module's imports)

    values: dict[str, Any] = {}
    for f, spec in declared(cls):
        built = (spec or f.metadata).get("built")
        if f.name in given:
            values[f.name] = given[f.name]
        elif only is not None and f.name not in only:
            continue
        elif built is not None:
            values[f.name] = BUILDERS[built](args, inputs)
        elif spec is not None:
            value = getattr(args, spec.get("dest", f.name))
            if spec.get("action") == "append":
                value = tuple(value) if value else field_default(f)
            values[f.name] = value
    return config_of(cls, **values)  # as the Python API builds it


def flags_of(cls: type[Any]) -> dict[str, list[str]]:
    """Field name -> the option strings the CLI gives it (for tests and docs)."""
    out: dict[str, list[str]] = {}
    for f, spec in declared(cls):
        if spec is not None:
            out[f.name] = str(spec["flag"]).split() + [s for e in spec.get("extra", ()) for s in str(e["flag"]).split()]
    return out
