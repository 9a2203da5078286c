"""Maps: descriptors and poses of posed map images, stored as an MCAP map log."""

from logloc.mapdb.mapdb import MAP_METADATA, METHOD_ATTACHMENT, MapCamera, MapDB, load_map

__all__ = ["MAP_METADATA", "METHOD_ATTACHMENT", "MapCamera", "MapDB", "load_map"]
