"""The Rerun bridge: the only package that imports ``rerun`` (the SDK).

Modules: :mod:`.sink` (the sink a replay logs to), :mod:`.layout` (the viewer layout,
colours, array conversions), :mod:`.evaluation` (an evaluation's curves).

:class:`RerunSink` receives each stage's output from the pipeline and logs it into one entity
tree that mirrors the stages::

    camera/raw, camera/panorama, camera/filtered       images
    descriptor/magnitude, descriptor/phase             the descriptor as images
    descriptor/distance/best, .../second               distance to the best two nodes
    map                                                the map frame (RIGHT_HAND_Z_UP, metres)
    map/nodes, map/springs, map/current                the spring graph in the map frame
    map/heading                                        the frame's heading in the map frame
    map/candidates                                     the top-k nodes of the frame
    map/belief, map/pose, map/single                   with --sequence: the belief over the
                                                       nodes (size and colour), the filtered
                                                       pose, the single-frame best node
    map/truth, map/truth_links                         ground truth after similarity alignment
    map/eye                                            the Map view's top-down viewpoint
    map/energy                                         the map's energy after each insertion
                                                       (spring relaxation, pose-graph cost,
                                                       layout spring energy)
    errors/position_m, errors/heading_deg              against ground truth
    timing/<stage>_ms                                  per-stage timing
    log                                                warnings and the summary

The map is drawn in a 3-D view, not a 2-D one: a 2-D view draws +y down (the image
convention), which would mirror the map (x right, y up, heading counter-clockwise). So the map
entities are 3-D (``Points3D``, ``LineStrips3D``, ``Arrows3D``) at z = 0 under
``ViewCoordinates.RIGHT_HAND_Z_UP`` and are logged in true map coordinates (y is never negated,
so hovering shows map coordinates). The Map view looks at them through ``map/eye``, a pinhole
camera above the map looking down -z with +y up on screen, which the view tracks
(``EyeControls3D(tracking_entity=...)``); it is moved with every logged graph so that the whole
map (and the ground truth) stays framed as it grows (over a reference map it stays put).
Dragging in the view takes the eye over from ``map/eye``.

``map/heading`` is an arrow at the frame's best node pointing the way the frame faces in the
map frame (``FrameResult.map_heading_rad``): the node's heading in the map frame (with
odometry, its bias-corrected odometry yaw; ``TopologicalMap.headings``, ``MapData.headings``)
plus the frame's heading relative to the node from the descriptors. It is not drawn where the
node's heading is unknown: an appearance-only map (its frame is arbitrary up to a rotation and
a reflection), a map file saved without headings, nodes without odometry; once an arrow was
drawn, such a frame logs an empty one so that no earlier arrow stays on screen.

Per-frame rows and time series are collected for a few frames and sent as columns
(``send_columns``), which costs a fraction of one ``log`` call per row; the whole map graph is
logged less often as it grows. Timelines: ``frame`` (sequence) and ``message_log_time``
(timestamp, so the log's raw topics line up when embedded with ``--embed-log``).
"""

from appmap.viz.rerun_bridge.evaluation import send_evaluation
from appmap.viz.rerun_bridge.layout import LOG_TIME, MAP_EYE, blueprint, eye_position
from appmap.viz.rerun_bridge.sink import RerunSink

__all__ = ["LOG_TIME", "MAP_EYE", "RerunSink", "blueprint", "eye_position", "send_evaluation"]
