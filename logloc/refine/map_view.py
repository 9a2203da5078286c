"""What refinement reads of a map: protocols that ``logloc.mapdb``'s MapCamera and LocalMap
satisfy, so that refine (whose features and points the map stores) never imports mapdb."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np
from numpy.typing import NDArray


class MapLocalFeatures(Protocol):
    """One map camera's local features: row i of each sequence is map image i."""

    @property
    def descriptors(self) -> Sequence[NDArray[np.uint8]]: ...  # (N_i, 128) 8-bit SIFT

    @property
    def point_ids(self) -> Sequence[NDArray[np.int32]]: ...  # (N_i,) into points, -1: none

    @property
    def points(self) -> NDArray[np.float32]: ...  # (P, 3) world points


class MapImages(Protocol):
    """A map camera's images as refinement reads them: their centres and local features."""

    @property
    def positions(self) -> NDArray[np.float64]: ...  # (N, 3) camera centres, world frame

    @property
    def local(self) -> MapLocalFeatures | None: ...  # None: a retrieval-only map
