"""Importers: image databases on disk to ROS 2 MCAP logs (frames and ground truth).

Modules, one layout each:

- :mod:`~recorders.importers.folder` -- a folder of images and a poses CSV;
- :mod:`~recorders.importers.bielefeld` -- the Bielefeld panoramic image database;
- :mod:`~recorders.importers.bob` -- a BoB robotics image database;
- :mod:`~recorders.importers.common` -- what they share (the writer that counts what it skips,
  image files read safely, CSV tables, exact times).
"""
