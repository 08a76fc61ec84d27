"""ROS 2 message definitions as an MCAP `ros2msg` schema holds them: the type's .msg text followed by
every type it depends on, each introduced by a line of 80 '=' and `MSG: pkg/Type` (the layout that
rosbag2_storage_mcap writes). The texts are the upstream .msg files (rcl_interfaces / common_interfaces,
Humble to Jazzy), comments shortened."""

from __future__ import annotations

SEPARATOR = "=" * 80

# --- leaf definitions (pkg/Type without /msg/, as dependency headers spell them) -------------------
_TEXT = {
    "builtin_interfaces/Time": """\
# This message communicates ROS Time defined here:
# https://design.ros2.org/articles/clock_and_time.html

# The seconds component, valid over all int32 values.
int32 sec

# The nanoseconds component, valid in the range [0, 10e9).
uint32 nanosec
""",
    "builtin_interfaces/Duration": """\
# Duration defines a period between two time points.
# Seconds component, range is valid over any possible int32 value.
int32 sec

# Nanoseconds component in the range of [0, 10e9).
uint32 nanosec
""",
    "std_msgs/Header": """\
# Standard metadata for higher-level stamped data types.
# This is generally used to communicate timestamped data
# in a particular coordinate frame.

# Two-integer timestamp that is expressed as seconds and nanoseconds.
builtin_interfaces/Time stamp

# Transform frame with which this data is associated.
string frame_id
""",
    "std_msgs/String": """\
# This was originally provided as an example message.
string data
""",
    "std_msgs/MultiArrayDimension": """\
string label   # label of given dimension
uint32 size    # size of given dimension (in type units)
uint32 stride  # stride of given dimension
""",
    "std_msgs/MultiArrayLayout": """\
# The multiarray declares a generic multi-dimensional array of a
# particular data type.  Dimensions are ordered from outer most
# to inner most.
#
# Accessors should ALWAYS be written in terms of dimension stride
# and specified outer-most dimension first.
#
# multiarray(i,j,k) = data[data_offset + dim_stride[1]*i + dim_stride[2]*j + k]

MultiArrayDimension[] dim # Array of dimension properties
uint32 data_offset        # padding bytes at front of data
""",
    "std_msgs/Float64MultiArray": """\
# This was originally provided as an example message.
# Please look at the MultiArrayLayout message definition for
# documentation on all multiarrays.

MultiArrayLayout  layout        # specification of data layout
float64[]         data          # array of data
""",
    "sensor_msgs/Image": """\
# This message contains an uncompressed image
# (0, 0) is at top-left corner of image

std_msgs/Header header # Header timestamp should be acquisition time of image
                             # Header frame_id should be optical frame of camera

uint32 height                # image height, that is, number of rows
uint32 width                 # image width, that is, number of columns

# The legal values for encoding are in file include/sensor_msgs/image_encodings.hpp
# If you want to standardize a new string format, join
# ros-users@lists.ros.org and send an email proposing a new encoding.

string encoding       # Encoding of pixels -- channel meaning, ordering, size
                      # taken from the list of strings in include/sensor_msgs/image_encodings.hpp

uint8 is_bigendian    # is this data bigendian?
uint32 step           # Full row length in bytes
uint8[] data          # actual matrix data, size is (step * rows)
""",
    "sensor_msgs/CompressedImage": """\
# This message contains a compressed image.

std_msgs/Header header # Header timestamp should be acquisition time of image
                             # Header frame_id should be optical frame of camera

string format                # Specifies the format of the data
                             #   Acceptable values:
                             #     jpeg, png, tiff

uint8[] data                 # Compressed image buffer
""",
    "sensor_msgs/JointState": """\
# This is a message that holds data to describe the state of a set of torque controlled joints.
#
# The state of each joint (revolute or prismatic) is defined by:
#  * the position of the joint (rad or m),
#  * the velocity of the joint (rad/s or m/s) and
#  * the effort that is applied in the joint (Nm or N).
#
# All arrays in this message should have the same size, or be empty.

std_msgs/Header header

string[] name
float64[] position
float64[] velocity
float64[] effort
""",
    "sensor_msgs/RegionOfInterest": """\
# This message is used to specify a region of interest within an image.

uint32 x_offset  # Leftmost pixel of the ROI
                 # (0 if the ROI includes the left edge of the image)
uint32 y_offset  # Topmost pixel of the ROI
                 # (0 if the ROI includes the top edge of the image)
uint32 height    # Height of ROI
uint32 width     # Width of ROI

# True if a distinct rectified ROI should be calculated from the "raw"
# ROI in this message.
bool do_rectify
""",
    "sensor_msgs/CameraInfo": """\
# This message defines meta information for a camera.

std_msgs/Header header # Header timestamp should be acquisition time of image

uint32 height
uint32 width

# The distortion model used. Supported models are listed in
# sensor_msgs/distortion_models.hpp.
string distortion_model

float64[] d          # The distortion parameters
float64[9]  k        # 3x3 row-major intrinsic matrix
float64[9]  r        # 3x3 row-major rectification matrix
float64[12] p        # 3x4 row-major projection matrix

uint32 binning_x
uint32 binning_y

RegionOfInterest roi
""",
    "trajectory_msgs/JointTrajectoryPoint": """\
# Each trajectory point specifies either positions[, velocities[, accelerations]]
# or positions[, effort] for the trajectory to be executed.
# All specified values are in the same order as the joint names in JointTrajectory.msg.

float64[] positions
float64[] velocities
float64[] accelerations
float64[] effort

# Desired time from the trajectory start to arrive at this trajectory point.
builtin_interfaces/Duration time_from_start
""",
    "trajectory_msgs/JointTrajectory": """\
# The header is used to specify the coordinate frame and the reference time for
# the trajectory durations
std_msgs/Header header

# The names of the active joints in each trajectory point. These names are
# ordered and must correspond to the values in each trajectory point.
string[] joint_names

# Array of trajectory points, which describe the positions, velocities,
# accelerations and/or efforts of the joints at each time point.
JointTrajectoryPoint[] points
""",
    "geometry_msgs/Point": "# This contains the position of a point in free space\nfloat64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": ("# This represents an orientation in free space in quaternion form.\n\n"
                                 "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"),
    "geometry_msgs/Pose": ("# A representation of pose in free space, composed of position and orientation.\n\n"
                           "Point position\nQuaternion orientation\n"),
    "geometry_msgs/PoseStamped": "# A Pose with reference coordinate frame and timestamp\n\nstd_msgs/Header header\nPose pose\n",
}

# Dependencies in the order rosbag2 lists them (depth first, each once).
_DEPS = {
    "std_msgs/Header": ["builtin_interfaces/Time"],
    "std_msgs/MultiArrayLayout": ["std_msgs/MultiArrayDimension"],
    "std_msgs/Float64MultiArray": ["std_msgs/MultiArrayLayout"],
    "sensor_msgs/Image": ["std_msgs/Header"],
    "sensor_msgs/CompressedImage": ["std_msgs/Header"],
    "sensor_msgs/JointState": ["std_msgs/Header"],
    "sensor_msgs/CameraInfo": ["std_msgs/Header", "sensor_msgs/RegionOfInterest"],
    "trajectory_msgs/JointTrajectoryPoint": ["builtin_interfaces/Duration"],
    "trajectory_msgs/JointTrajectory": ["std_msgs/Header", "trajectory_msgs/JointTrajectoryPoint"],
    "geometry_msgs/Pose": ["geometry_msgs/Point", "geometry_msgs/Quaternion"],
    "geometry_msgs/PoseStamped": ["std_msgs/Header", "geometry_msgs/Pose"],
}


def _short(datatype: str) -> str:
    """sensor_msgs/msg/Image → sensor_msgs/Image."""
    pkg, *rest = datatype.split("/")
    return f"{pkg}/{rest[-1]}"


def _closure(name: str, seen: list[str]) -> None:
    for dep in _DEPS.get(name, []):
        if dep not in seen:
            seen.append(dep)
            _closure(dep, seen)


def msgdef(datatype: str) -> str:
    """The full `ros2msg` schema text of `datatype` (for example "sensor_msgs/msg/Image")."""
    name = _short(datatype)
    if name not in _TEXT:
        raise KeyError(f"no message definition for {datatype}; known: {sorted(_TEXT)}")
    deps: list[str] = []
    _closure(name, deps)
    parts = [_TEXT[name].rstrip("\n")]
    for dep in deps:
        parts.append(f"{SEPARATOR}\nMSG: {dep}\n{_TEXT[dep].rstrip(chr(10))}")
    return "\n".join(parts) + "\n"


DATATYPES = [
    "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/JointState",
    "sensor_msgs/msg/CameraInfo", "std_msgs/msg/String", "std_msgs/msg/Float64MultiArray",
    "trajectory_msgs/msg/JointTrajectory", "geometry_msgs/msg/PoseStamped",
]
