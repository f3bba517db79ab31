"""Localization: which map nodes a frame is at, and which way it faces.

Modules, one concept each:

- :mod:`~appmap.localize.store` -- the nodes' descriptors and the nearest-neighbour search;
- :mod:`~appmap.localize.verify` -- verification of the shortlist by rotation-aligned spectra;
- :mod:`~appmap.localize.localizer` -- the best nodes of a frame with their headings;
- :mod:`~appmap.localize.sequence` -- a Bayes filter over the nodes along a sequence of frames.
"""
