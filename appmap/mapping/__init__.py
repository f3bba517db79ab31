"""The map: one node per frame, laid out from appearance and, when there is odometry, as a
pose graph.

Modules, one concept each:

- :mod:`~appmap.mapping.params` -- the settings, in nested frozen sections;
- :mod:`~appmap.mapping.spring` -- the mass-spring-damper physics of the first seed (eqs. 4-5);
- :mod:`~appmap.mapping.folds` -- false minima (folds) of a relaxed layout;
- :mod:`~appmap.mapping.seed` -- the first seed's incremental spring map as published;
- :mod:`~appmap.mapping.batch` -- the first seed's batch map;
- :mod:`~appmap.mapping.appearance` -- the appearance graph and the appearance-only layout;
- :mod:`~appmap.mapping.landmarks` -- graph geodesics to landmarks and landmark MDS;
- :mod:`~appmap.mapping.posegraph` -- the map with odometry (GTSAM);
- :mod:`~appmap.mapping.topomap` -- the incremental map over these parts;
- :mod:`~appmap.mapping.mapfile` -- saved maps (versioned ``.npz``, never pickled);
- :mod:`~appmap.mapping.quality` -- a map against the ground truth of its nodes;
- :mod:`~appmap.mapping.route` -- shortest routes over the map's graph.
"""

from appmap.mapping.batch import InitLayout, appearance_springs, build_batch
from appmap.mapping.params import (
    AppearanceParams,
    MapParams,
    OdometryParams,
    SeedParams,
)
from appmap.mapping.topomap import TopologicalMap
from appmap.mapping.update import MapUpdate

__all__ = ["AppearanceParams", "InitLayout", "MapParams", "MapUpdate", "OdometryParams",
           "SeedParams", "TopologicalMap", "appearance_springs", "build_batch"]
