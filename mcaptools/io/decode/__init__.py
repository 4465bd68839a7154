"""Message decoders: MCAP message bytes -> the vocabulary of `mcaptools.types`.

`decoder_for(message_encoding, schema_name, schema_data)` returns a `Decoder` for the
messages this package understands, or None for any other channel (those are only copied).
The reader asks once per channel and caches the answer.

Kinds and what their decoders return (topic and log_time are passed in by the reader):
  "image"        -> CameraFrame          (foxglove.RawImage/CompressedImage, sensor_msgs Image/CompressedImage)
  "scan"         -> LidarScan            (foxglove.PointCloud, sensor_msgs/msg/PointCloud2)
  "calibration"  -> CameraCalibration    (foxglove.CameraCalibration, sensor_msgs/msg/CameraInfo)
  "transforms"   -> list[Transform]      (foxglove.FrameTransform(s), tf2_msgs/msg/TFMessage)
  "boxes"        -> BoxesMessage         (mcaptools.PedestrianBoxes, protobuf or ros2msg)
Decoders raise `mcaptools.errors.DecodeError` (with the reason) on a message they cannot read.
"""
