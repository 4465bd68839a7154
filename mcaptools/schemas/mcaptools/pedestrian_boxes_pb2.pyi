import datetime

from google.protobuf import timestamp_pb2 as _timestamp_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class PedestrianBox(_message.Message):
    __slots__ = ("track_id", "x_min", "y_min", "x_max", "y_max", "score", "source", "range_m", "visibility")
    class Source(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        UNKNOWN: _ClassVar[PedestrianBox.Source]
        RGB: _ClassVar[PedestrianBox.Source]
        DEPTH: _ClassVar[PedestrianBox.Source]
        FUSED: _ClassVar[PedestrianBox.Source]
        PREDICTED: _ClassVar[PedestrianBox.Source]
        TRUTH: _ClassVar[PedestrianBox.Source]
    UNKNOWN: PedestrianBox.Source
    RGB: PedestrianBox.Source
    DEPTH: PedestrianBox.Source
    FUSED: PedestrianBox.Source
    PREDICTED: PedestrianBox.Source
    TRUTH: PedestrianBox.Source
    TRACK_ID_FIELD_NUMBER: _ClassVar[int]
    X_MIN_FIELD_NUMBER: _ClassVar[int]
    Y_MIN_FIELD_NUMBER: _ClassVar[int]
    X_MAX_FIELD_NUMBER: _ClassVar[int]
    Y_MAX_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    RANGE_M_FIELD_NUMBER: _ClassVar[int]
    VISIBILITY_FIELD_NUMBER: _ClassVar[int]
    track_id: int
    x_min: float
    y_min: float
    x_max: float
    y_max: float
    score: float
    source: PedestrianBox.Source
    range_m: float
    visibility: float
    def __init__(self, track_id: _Optional[int] = ..., x_min: _Optional[float] = ..., y_min: _Optional[float] = ..., x_max: _Optional[float] = ..., y_max: _Optional[float] = ..., score: _Optional[float] = ..., source: _Optional[_Union[PedestrianBox.Source, str]] = ..., range_m: _Optional[float] = ..., visibility: _Optional[float] = ...) -> None: ...

class PedestrianBoxes(_message.Message):
    __slots__ = ("timestamp", "frame_id", "boxes")
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    BOXES_FIELD_NUMBER: _ClassVar[int]
    timestamp: _timestamp_pb2.Timestamp
    frame_id: str
    boxes: _containers.RepeatedCompositeFieldContainer[PedestrianBox]
    def __init__(self, timestamp: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., frame_id: _Optional[str] = ..., boxes: _Optional[_Iterable[_Union[PedestrianBox, _Mapping]]] = ...) -> None: ...
