"""ROS 2 message definitions (ros2msg text, as rosbag2 stores them) and fast CDR encoders.

`full_definition(name)` gives the text an MCAP schema record carries: the message's own
definition followed by each dependency once, separated as rosbag2 separates them. The
encoders write little-endian CDR with fixed layouts; bulk data is copied in one piece.
"""

from __future__ import annotations

from dataclasses import dataclass

DEFINITION_SEPARATOR = "=" * 80
"""The line rosbag2 puts between concatenated message definitions."""

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
PEDESTRIAN_BOXES = "mcaptools/msg/PedestrianBoxes"
IMAGE_ANNOTATIONS = "foxglove_msgs/msg/ImageAnnotations"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"

MARKER_CUBE = 1
MARKER_TEXT = 9
"""visualization_msgs/Marker.CUBE and TEXT_VIEW_FACING."""
MARKER_LABELS_SUFFIX = "/labels"
"""ped-annotate's /pedestrians/scene as a MarkerArray: a track's cube in the namespace of its
camera topic, its label (TEXT_VIEW_FACING, same id) in that namespace + this."""

_DEFINITIONS: dict[str, str] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "builtin_interfaces/Duration": "int32 sec\nuint32 nanosec\n",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "sensor_msgs/Image": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
        "uint8 is_bigendian\nuint32 step\nuint8[] data\n"
    ),
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n",
    "sensor_msgs/PointField": (
        "uint8 INT8    = 1\nuint8 UINT8   = 2\nuint8 INT16   = 3\nuint8 UINT16  = 4\n"
        "uint8 INT32   = 5\nuint8 UINT32  = 6\nuint8 FLOAT32 = 7\nuint8 FLOAT64 = 8\n"
        "string name\nuint32 offset\nuint8  datatype\nuint32 count\n"
    ),
    "sensor_msgs/PointCloud2": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\n"
        "bool    is_bigendian\nuint32  point_step\nuint32  row_step\nuint8[] data\n"
        "bool is_dense\n"
    ),
    "sensor_msgs/RegionOfInterest": (
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"
    ),
    "sensor_msgs/CameraInfo": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
        "float64[] d\nfloat64[9]  k\nfloat64[9]  r\nfloat64[12] p\nuint32 binning_x\n"
        "uint32 binning_y\nRegionOfInterest roi\n"
    ),
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/Transform": "Vector3 translation\nQuaternion rotation\n",
    "geometry_msgs/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"
    ),
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
    "mcaptools/PedestrianBox": (
        "uint8 UNKNOWN = 0\nuint8 RGB = 1\nuint8 DEPTH = 2\nuint8 FUSED = 3\n"
        "uint8 PREDICTED = 4\nuint8 TRUTH = 5\n"
        "uint32 track_id\nfloat64 x_min\nfloat64 y_min\nfloat64 x_max\nfloat64 y_max\n"
        "float64 score\nuint8 source\nfloat64 range_m\nfloat64 visibility\n"
    ),
    "mcaptools/PedestrianBoxes": "std_msgs/Header header\nPedestrianBox[] boxes\n",
    # foxglove_msgs (ros-foxglove-msgs): what Foxglove draws on ROS 2 images
    "foxglove_msgs/Point2": "float64 x\nfloat64 y\n",
    "foxglove_msgs/Color": "float64 r\nfloat64 g\nfloat64 b\nfloat64 a\n",
    "foxglove_msgs/CircleAnnotation": (
        "builtin_interfaces/Time timestamp\nfoxglove_msgs/Point2 position\nfloat64 diameter\n"
        "float64 thickness\nfoxglove_msgs/Color fill_color\nfoxglove_msgs/Color outline_color\n"
    ),
    "foxglove_msgs/PointsAnnotation": (
        "uint8 UNKNOWN=0\nuint8 POINTS=1\nuint8 LINE_LOOP=2\nuint8 LINE_STRIP=3\n"
        "uint8 LINE_LIST=4\nbuiltin_interfaces/Time timestamp\nuint8 type\n"
        "foxglove_msgs/Point2[] points\nfoxglove_msgs/Color outline_color\n"
        "foxglove_msgs/Color[] outline_colors\nfoxglove_msgs/Color fill_color\n"
        "float64 thickness\n"
    ),
    "foxglove_msgs/TextAnnotation": (
        "builtin_interfaces/Time timestamp\nfoxglove_msgs/Point2 position\nstring text\n"
        "float64 font_size\nfoxglove_msgs/Color text_color\n"
        "foxglove_msgs/Color background_color\n"
    ),
    "foxglove_msgs/ImageAnnotations": (
        "foxglove_msgs/CircleAnnotation[] circles\nfoxglove_msgs/PointsAnnotation[] points\n"
        "foxglove_msgs/TextAnnotation[] texts\n"
    ),
    # visualization_msgs/Marker as Humble and Jazzy define it (with the texture fields)
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Pose": "Point position\nQuaternion orientation\n",
    "std_msgs/ColorRGBA": "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n",
    "visualization_msgs/UVCoordinate": "float32 u\nfloat32 v\n",
    "visualization_msgs/MeshFile": "string filename\nuint8[] data\n",
    "visualization_msgs/Marker": (
        "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\n"
        "int32 LINE_LIST=5\nint32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\n"
        "int32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\nint32 TRIANGLE_LIST=11\n"
        "int32 ARROW_STRIP=12\nint32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n"
        "std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n"
        "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n"
        "builtin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\n"
        "std_msgs/ColorRGBA[] colors\nstring texture_resource\n"
        "sensor_msgs/CompressedImage texture\nUVCoordinate[] uv_coordinates\nstring text\n"
        "string mesh_resource\nMeshFile mesh_file\nbool mesh_use_embedded_materials\n"
    ),
    "visualization_msgs/MarkerArray": "Marker[] markers\n",
}

_DEPENDENCIES: dict[str, tuple[str, ...]] = {
    "std_msgs/Header": ("builtin_interfaces/Time",),
    "sensor_msgs/Image": ("std_msgs/Header",),
    "sensor_msgs/CompressedImage": ("std_msgs/Header",),
    "sensor_msgs/PointCloud2": ("std_msgs/Header", "sensor_msgs/PointField"),
    "sensor_msgs/CameraInfo": ("std_msgs/Header", "sensor_msgs/RegionOfInterest"),
    "geometry_msgs/Transform": ("geometry_msgs/Vector3", "geometry_msgs/Quaternion"),
    "geometry_msgs/TransformStamped": ("std_msgs/Header", "geometry_msgs/Transform"),
    "tf2_msgs/TFMessage": ("geometry_msgs/TransformStamped",),
    "mcaptools/PedestrianBoxes": ("std_msgs/Header", "mcaptools/PedestrianBox"),
    "foxglove_msgs/CircleAnnotation": (
        "builtin_interfaces/Time",
        "foxglove_msgs/Point2",
        "foxglove_msgs/Color",
    ),
    "foxglove_msgs/PointsAnnotation": (
        "builtin_interfaces/Time",
        "foxglove_msgs/Point2",
        "foxglove_msgs/Color",
    ),
    "foxglove_msgs/TextAnnotation": (
        "builtin_interfaces/Time",
        "foxglove_msgs/Point2",
        "foxglove_msgs/Color",
    ),
    "foxglove_msgs/ImageAnnotations": (
        "foxglove_msgs/CircleAnnotation",
        "foxglove_msgs/PointsAnnotation",
        "foxglove_msgs/TextAnnotation",
    ),
    "geometry_msgs/Pose": ("geometry_msgs/Point", "geometry_msgs/Quaternion"),
    "visualization_msgs/Marker": (
        "std_msgs/Header",
        "geometry_msgs/Pose",
        "geometry_msgs/Vector3",
        "std_msgs/ColorRGBA",
        "builtin_interfaces/Duration",
        "sensor_msgs/CompressedImage",
        "visualization_msgs/UVCoordinate",
        "visualization_msgs/MeshFile",
    ),
    "visualization_msgs/MarkerArray": ("visualization_msgs/Marker",),
}


def short_name(name: str) -> str:
    """'pkg/msg/Type' -> 'pkg/Type' (names without the 'msg' part are returned unchanged)."""
    parts = name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return f"{parts[0]}/{parts[2]}"
    return name


def _dependency_order(name: str) -> list[str]:
    """Every type `name` depends on, depth first, each once."""
    order: list[str] = []

    def visit(dep: str) -> None:
        for child in _DEPENDENCIES.get(dep, ()):
            if child not in order:
                order.append(child)
                visit(child)

    visit(name)
    return order


def full_definition(name: str) -> str:
    """The concatenated ros2msg text of message `name` ('pkg/msg/Type') and its dependencies."""
    key = short_name(name)
    parts = [_DEFINITIONS[key]]
    for dep in _dependency_order(key):
        parts.append(f"{DEFINITION_SEPARATOR}\nMSG: {dep}\n{_DEFINITIONS[dep]}")
    return "".join(parts)


class PointFieldType:
    """sensor_msgs/PointField datatypes (signed first: swapped relative to foxglove)."""

    INT8 = 1
    UINT8 = 2
    INT16 = 3
    UINT16 = 4
    INT32 = 5
    UINT32 = 6
    FLOAT32 = 7
    FLOAT64 = 8


@dataclass(frozen=True)
class PointField:
    """One sensor_msgs/PointField."""

    name: str
    offset: int
    datatype: int
    count: int = 1
