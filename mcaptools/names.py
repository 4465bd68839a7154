"""Names shared across the package, each defined once: the topics of the channel contract
(DESIGN.md; `annotations.py` writes them), the transform topics and frames of the logs we read
and write, and their encodings."""

from __future__ import annotations

from typing import Literal

# -- the channel contract: suffixes after a camera topic C (or the LiDAR topic L) -----------
DEPTH = "/depth"
"""C/depth: LiDAR z-depth in metres projected into C (32FC1, 0 = no point)."""
DEPTH_COLOR = "/depth_color"
"""C/depth_color: the same with a jet colour map (rgb8)."""
RANGE_IMAGE = "/range_image"
"""L/range_image: the spherical range image of each scan (32FC1)."""
PEDESTRIANS = "/pedestrians"
"""C/pedestrians: detections and tracks drawn (ImageAnnotations)."""
DETECTIONS = "/pedestrians/detections"
"""C/pedestrians/detections: every detection of the frame, with its source."""
TRACKS = "/pedestrians/tracks"
"""C/pedestrians/tracks: the confirmed tracks of the frame, with their ids."""
TRUTH = "/pedestrians/truth"
"""C/pedestrians/truth: ground truth, where a log has it (simulated and converted logs)."""
TRUTH_IGNORE = "/pedestrians/truth_ignore"
"""C/pedestrians/truth_ignore: truth that counts neither for nor against (MOT distractors)."""
SCENE_TOPIC = "/pedestrians/scene"
SCENE_NAMESPACE = "pedestrians"
"""The namespace of every cube (a ROS 2 Marker's ns): ids are the run's across cameras, so a
pedestrian two cameras see is one marker."""
"""A cube per located track, in the LiDAR frame (SceneUpdate)."""

# -- transforms -----------------------------------------------------------------------------
TF_STATIC_TOPIC = "/tf_static"
"""Transforms that never change (latched), as ROS 2 records them."""
TF_TOPIC = "/tf"
"""Transforms that change over time."""
BASE_FRAME = "base_link"
"""The vehicle's frame (x forward, y left, z up), root of the sensors' transforms."""
ODOM_FRAME = "odom"
"""The world-fixed frame of the vehicle's odometry (ROS REP 105): odom -> base_link on /tf."""

# -- encodings ------------------------------------------------------------------------------
LogEncoding = Literal["foxglove", "ros2"]
"""How a log's messages are encoded: Foxglove protobuf schemas, or ROS 2 CDR with ros2msg."""
LOG_ENCODINGS: tuple[LogEncoding, ...] = ("foxglove", "ros2")
