"""Images: from a camera frame to the filtered panorama the descriptors see.

Modules, one concept each:

- :mod:`~appmap.image.camera` -- the camera model (CONVENTIONS section 2);
- :mod:`~appmap.image.codec` -- pixels in and out of ROS image messages and image files,
  sized from their headers before decoding;
- :mod:`~appmap.image.unwarp` -- unwarping and resampling to the working panorama;
- :mod:`~appmap.image.contrast` -- local contrast normalisation (the default filter);
- :mod:`~appmap.image.homomorphic` -- the first seed's homomorphic filter and its presets;
- :mod:`~appmap.image.filters` -- the filters by name (``--filter``).
"""
