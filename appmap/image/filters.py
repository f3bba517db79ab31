"""The illumination normalisations the pipeline can apply to a panorama, by name.

``--filter NAME`` and ``[filter] preset = NAME`` choose one.  ``contrast`` (local contrast
normalisation, :mod:`appmap.image.contrast`) is the default, chosen by the validation of
docs/generalization.md; the homomorphic filters of the first seed (:mod:`appmap.image.homomorphic`)
stay reachable under their preset names:

* ``contrast``: local contrast normalisation (default);
* ``robust``: a Butterworth high-pass of the log image (the former default, docs/filter.md);
* ``paper``: the first seed's homomorphic filter as published (D0 = 50, alphas 0.21 / 0.20);
* ``night``: log-domain local contrast plus gradient magnitude (docs/filter.md);
* ``off``: none.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from appmap.image.contrast import LocalContrast
from appmap.errors import ConfigError
from appmap.image.homomorphic import PRESETS, HomomorphicFilter

__all__ = ["FILTERS", "DEFAULT_FILTER", "make_filter"]

#: Filter names, the default first.
FILTERS: tuple[str, ...] = ("contrast", *PRESETS)
DEFAULT_FILTER = "contrast"

Filter = Callable[[np.ndarray], np.ndarray]


def make_filter(name: str, shape: tuple[int, int], elevation_span_deg: float = 70.0) -> Filter:
    """The filter ``name`` built for ``(rows, cols)`` panoramas: ``(n, rows, cols)`` in, float32
    of the same shape out."""
    if name == "contrast":
        return LocalContrast(shape, elevation_span_deg)
    if name in PRESETS:
        return HomomorphicFilter(PRESETS[name], shape)
    raise ConfigError(f"unknown filter {name!r}; choose one of {', '.join(FILTERS)}")
