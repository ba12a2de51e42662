"""Live streams: recordings played as a Foxglove WebSocket server, and Foxglove WebSocket streams
(a robot's ``foxglove_bridge``, ``hcviz serve-recording``) recorded into an hcviz MCAP as they arrive.

* :mod:`hcviz.live.source` — a recording's channels and raw messages, in file order, whatever
  format hcviz opens (MCAP of any writer, rosbag2, ROS 1 bag);
* :mod:`hcviz.live.server` — ``hcviz serve-recording``: :class:`~hcviz.live.server.RecordingServer`
  (``foxglove-sdk``, the ``foxglove`` extra);
* :mod:`hcviz.live.protocol` — the small part of the Foxglove WebSocket protocol a subscriber needs;
* :mod:`hcviz.live.client` — :func:`~hcviz.live.client.record_stream`: subscribe, record, reconnect.

A layer of its own above ``recording`` (it reads and writes recordings; no perception, no viser).
"""
