"""Which illumination filter a query log is localized with: the one its matches stand out in.

Two filters survive the validation (docs/generalization.md): ``contrast`` (local contrast
normalisation, the default: never below the plain reference where the query's light is the
map's, by day, dim or with the lamps off) and ``night`` (log-domain contrast plus gradient
magnitude: much better where the light is unlike the map's, lamps only against a daylight map,
and slightly worse by day). Neither is right for every log, and which one a log needs is in
the log: under the filter that suits it the best node stands out from the second.

:func:`appmap.process.choose_lighting` localizes the query's first block of frames against the
map under each candidate (:func:`distinctiveness`) and :func:`choose_filter` keeps the filter
whose matches are the more distinctive: the larger mean
confidence ``1 - d1 / d2`` (the ratio test of each frame's two best verified distances, a
scale-free number that two filters' distances can be compared by). Measured on the 288 cases
of the generalization study (docs/generalization.md, "Which filter"): chosen per log, the night
cases go from 0.50 to 0.83 recall@1 and the filter is ``contrast`` in every day, lamps-off and
cross-camera case and on the devsets, whose figures do not change.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from appmap.descriptors.base import Descriptor
from appmap.image.filters import DEFAULT_FILTER
from appmap.localize.localizer import Localizer
from appmap.localize.store import DescriptorStore
from appmap.localize.verify import SpectralVerifier

__all__ = ["CANDIDATES", "Choice", "choose_filter", "distinctiveness"]

#: the filters chosen between, the default first (it wins ties)
CANDIDATES = (DEFAULT_FILTER, "night")


@dataclass(frozen=True)
class Choice:
    """The chosen filter and each candidate's mean confidence over the frames it was tried on."""

    filter: str
    scores: dict[str, float]
    frames: int


def distinctiveness(descriptor: Descriptor, reference, described) -> float:
    """Mean ratio-test confidence of ``described`` frames (a ``FrameDescriber`` result: batch
    and verification records) localized against ``reference`` (MapData). The confidence
    reads the two best exact distances, which the localizer measures whatever its ``k``; the
    headings it measures are not wanted here, so it is asked for the best node's only."""
    store = DescriptorStore.from_arrays(reference.position, reference.orientation,
                                        reference.stamps_ns, reference.verify)
    verifier = SpectralVerifier() if described.records is not None and \
        reference.verify is not None else None
    localizer = Localizer(descriptor, store, 1, verifier=verifier)
    n = len(described.batch.position)
    found = localizer.localize_many(np.arange(n, dtype=np.int64), described.batch.position,
                                    described.batch.orientation, described.records)
    return float(np.mean([loc.confidence for loc in found])) if found else 0.0


def choose_filter(scores: dict[str, float]) -> str:
    """The candidate with the largest score (the first of ``CANDIDATES`` on a tie)."""
    best = CANDIDATES[0]
    for name in CANDIDATES[1:]:
        if name in scores and scores[name] > scores.get(best, -np.inf):
            best = name
    return best
