"""Message encoders: the vocabulary of `mcaptools.types` -> MCAP message bytes.

The twin of `io/decode/`: `foxglove.py` (protobuf, Foxglove's schemas and ours) and `ros2.py`
(CDR with ros2msg definitions), one encoder per message. `io/write.py` (ped-annotate's output)
and `io/sensorlog.py` (input-style logs for `simulate`, `convert` and the tests) use them.
"""
