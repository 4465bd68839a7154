"""mcaptools: annotate robotics drive logs (MCAP) with pedestrians from camera and LiDAR."""

__version__ = "0.1.0"
