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
- :mod:`~appmap.mapping.speed` -- the robot's speed along its odometry (step lengths smoothed);
- :mod:`~appmap.mapping.posegraph` -- the map with odometry (GTSAM);
- :mod:`~appmap.mapping.topomap` -- the incremental map over these parts;
- :mod:`~appmap.mapping.mapfile` -- saved maps (versioned ``.npz``, never pickled);
- :mod:`~appmap.mapping.quality` -- a map against the ground truth of its nodes;
- :mod:`~appmap.mapping.route` -- shortest routes over the map's graph.
"""

import importlib

#: where each name of the package is defined; imported on first use (PEP 562), so that
#: ``appmap.mapping.params`` (which the configuration needs) does not bring GTSAM and
#: scipy.stats into a run that only localizes (half a second of every process)
_NAMES = {
    "InitLayout": "batch", "appearance_springs": "batch", "build_batch": "batch",
    "AppearanceParams": "params", "MapParams": "params", "OdometryParams": "params",
    "SeedParams": "params", "TopologicalMap": "topomap", "MapUpdate": "update",
}

__all__ = ["AppearanceParams", "InitLayout", "MapParams", "MapUpdate", "OdometryParams",
           "SeedParams", "TopologicalMap", "appearance_springs", "build_batch"]


def __getattr__(name: str):
    if name in _NAMES:
        value = getattr(importlib.import_module(f"appmap.mapping.{_NAMES[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'appmap.mapping' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
