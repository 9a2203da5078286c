"""Decoders of MCAP channels: mcap's ROS 2, ROS 1 and protobuf decoder factories, JSON, and
logloc's own zero-copy CDR parser for compressed images; built once per channel, a schema that
fails to parse failing every message of its channel with the same error."""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mcap.decoder import DecoderFactory
from mcap.records import Channel, Schema

from logloc.errors import KIND_CORRUPT, KIND_UNSUPPORTED, LogReadError
from logloc.io import _cdr

# ROS 2 types whose CDR logloc parses itself on the hot path (zero-copy image bytes).
_FAST_CDR: dict[str, Callable[[bytes], Any]] = {
    "sensor_msgs/msg/CompressedImage": _cdr.parse_compressed_image,
}


class _JsonDecoderFactory(DecoderFactory):
    """Decodes channels with message encoding ``json`` into dicts (Foxglove JSON)."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        if message_encoding != "json":
            return None
        return lambda data: json.loads(bytes(data))


def _decoder_factories() -> list[DecoderFactory]:
    # deferred: the three decoder packages cost ~0.2 s; only a log with messages to decode needs them
    from mcap_protobuf.decoder import DecoderFactory as ProtobufFactory
    from mcap_ros1.decoder import DecoderFactory as Ros1Factory
    from mcap_ros2.decoder import DecoderFactory as Ros2Factory

    return [Ros2Factory(), Ros1Factory(), ProtobufFactory(), _JsonDecoderFactory()]


def _type_name(channel: Channel, schema: Schema | None) -> str:
    if schema is not None and schema.name:
        return schema.name
    return channel.metadata.get("type", "") if channel.metadata else ""




class ChannelDecoders:
    """The decoder of each channel of one file, made on first use.

    Args:
        path: the file (what errors name).
        schemas: its schemas by id (the caller's dict: schemas found later are seen).
        warn_once: ``(key, fmt, *args)``, to say once what a decoder library printed.
    """

    def __init__(self, path: Path, schemas: dict[int, Schema], warn_once: Callable[..., None]) -> None:
        self.path = path
        self._schemas = schemas
        self._warn_once = warn_once
        self._factories = _decoder_factories()
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        self._decoder_errors: dict[int, LogReadError] = {}

    def decoder(self, channel: Channel) -> Callable[[bytes], Any]:
        dec = self._decoders.get(channel.id)
        if dec is None:
            failed = self._decoder_errors.get(channel.id)
            if failed is not None:  # the schema was tried once; every message says the same
                raise LogReadError(failed.message, path=failed.path, kind=failed.kind)
            try:
                dec = self._make_decoder(channel)
            except LogReadError as err:
                self._decoder_errors[channel.id] = err
                raise
            self._decoders[channel.id] = dec
        return dec

    def _make_decoder(self, channel: Channel) -> Callable[[bytes], Any]:
        schema = self._schemas.get(channel.schema_id)
        if (
            channel.message_encoding == "cdr"
            and schema is not None
            and schema.name in _FAST_CDR
        ):
            return _FAST_CDR[schema.name]
        dec: Callable[[bytes], Any] | None = None
        for factory in self._factories:
            # The decoder libraries print what they dislike in a schema ("Error with:
            # ...") to stdout or stderr, where `logloc info --json` writes its JSON: keep
            # it off the terminal and say it once, as a warning naming the topic.
            said = io.StringIO()
            try:
                with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
                    dec = factory.decoder_for(channel.message_encoding, schema)
            except Exception as err:  # a schema the decoder library cannot parse
                raise LogReadError(
                    f"{self.path}: topic {channel.topic}: cannot parse schema "
                    f"{schema.name if schema else '?'}: {err}",
                    path=self.path, kind=KIND_CORRUPT,
                ) from err
            finally:
                text = " ".join(said.getvalue().split())
                if text:
                    self._warn_once(f"said{channel.id}", "%s: topic %s: the %s decoder said: %s",
                                    self.path, channel.topic, type(factory).__module__.split(".")[0],
                                    text[:300])
            if dec is not None:
                break
        if dec is None:
            enc = channel.message_encoding
            sname = f"{schema.name} ({schema.encoding})" if schema else "no schema"
            raise LogReadError(
                f"{self.path}: topic {channel.topic}: no decoder for message encoding "
                f"'{enc}' with {sname}", path=self.path, kind=KIND_UNSUPPORTED,
            )
        return dec
