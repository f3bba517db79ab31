"""Logs: ROS 2 MCAP files in and out, and the frames they hold.

Modules, one concept each (only this package imports ``mcap`` and ``rosbags``):

- :mod:`~appmap.log.ros` -- the ROS 2 message types, CDR decoding and message building
  (the only module importing ``rosbags``);
- :mod:`~appmap.log.chunks` -- MCAP records and chunks: layout, decompression, parsing;
- :mod:`~appmap.log.damage` -- what a read may cost (limits) and what it lost (damage);
- :mod:`~appmap.log.scan` -- the streaming, fault-tolerant scan of a log;
- :mod:`~appmap.log.writer` -- writing a log;
- :mod:`~appmap.log.replay` -- frames out of a log, paired with odometry and ground truth;
- :mod:`~appmap.log.recover` -- ``appmap recover``: the readable part of a damaged log;
- :mod:`~appmap.log.info` -- ``appmap info``: what a log holds.
"""
