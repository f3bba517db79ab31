"""Global-appearance descriptors, registered by name (``--descriptor fourier|pca|gist``).

Modules, one concept each:

- :mod:`~appmap.descriptors.base` -- what every descriptor offers the pipeline;
- :mod:`~appmap.descriptors.fourier` -- the Fourier signature;
- :mod:`~appmap.descriptors.pca` -- rotational PCA (the eigenspace of spinning images);
- :mod:`~appmap.descriptors.gist` -- Gist-Gabor;
- :mod:`~appmap.descriptors.registry` -- the descriptors by name, built from their parameters;
- ``_shared`` -- what they share (panorama checks, the heading search :func:`maximise_trig_poly`).
"""

from appmap.descriptors._shared import maximise_trig_poly

__all__ = ["maximise_trig_poly"]
