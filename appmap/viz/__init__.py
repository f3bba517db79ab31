"""Viewing: what the pipeline tells a viewer, and the Rerun viewer itself.

Modules, one concept each:

- :mod:`~appmap.viz.sinks` -- the records the pipeline sends after each frame, the sink
  protocol and the null sink (the default: the algorithms never know about a viewer);
- :mod:`~appmap.viz.rerun_bridge` -- the sink that logs to Rerun (the only module that
  imports ``rerun``);
- :mod:`~appmap.viz.viewer` -- the Rerun viewer binary as a process.
"""
