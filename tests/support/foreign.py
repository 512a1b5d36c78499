"""Recordings as other tools write them: ROS 2 (CDR), protobuf and ROS 1 messages, written with
the mcap project's own writers, for the tests of ``stlc check`` on files stlc did not write."""

from __future__ import annotations

from pathlib import Path

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

#: geometry_msgs/msg/PoseStamped as rosbag2 stores it: the type, then each dependency after a rule.
POSE_STAMPED = "\n".join([
    "std_msgs/Header header", "geometry_msgs/Pose pose", "=" * 80, "MSG: std_msgs/Header",
    "builtin_interfaces/Time stamp", "string frame_id", "=" * 80, "MSG: builtin_interfaces/Time", "int32 sec",
    "uint32 nanosec", "=" * 80, "MSG: geometry_msgs/Pose", "Point position", "Quaternion orientation", "=" * 80,
    "MSG: geometry_msgs/Point", "float64 x", "float64 y", "float64 z", "=" * 80, "MSG: geometry_msgs/Quaternion",
    "float64 x 0", "float64 y 0", "float64 z 0", "float64 w 1",
])

#: sensor_msgs/msg/LaserScan, cut to what the tests read: an array field.
SCAN = "\n".join(["float32 angle_min", "float32[] ranges"])


def pose(ns: int, x: float, y: float, stamp_ns: int | None = None) -> dict:
    stamp = ns if stamp_ns is None else stamp_ns
    return {"header": {"stamp": {"sec": stamp // 10**9, "nanosec": stamp % 10**9}, "frame_id": "map"},
            "pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}


def write_ros2(path: Path, topics: dict[str, list[tuple[int, dict]]], *, types: dict[str, tuple[str, str]] | None = None,
               chunk_size: int = 1 << 20) -> None:
    """``topics``: topic -> [(log time ns, message dict)]; PoseStamped unless ``types`` gives
    (type name, definition); messages written in log-time order across topics."""
    from mcap_ros2.writer import Writer

    types = types or {}
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=chunk_size)
        schemas = {t: writer.register_msgdef(*types.get(t, ("geometry_msgs/msg/PoseStamped", POSE_STAMPED)))
                   for t in topics}
        items = sorted((ns, t, m) for t, msgs in topics.items() for ns, m in msgs)
        for ns, t, m in items:
            writer.write_message(t, schemas[t], m, log_time=ns, publish_time=ns + 1000)
        writer.finish()


def odometry_class():
    """A protobuf message type ``test.Odometry {Timestamp timestamp; double x, y; repeated double ranges}``,
    built from a descriptor (no generated code)."""
    from google.protobuf import timestamp_pb2

    pool = descriptor_pool.DescriptorPool()
    ts = descriptor_pb2.FileDescriptorProto()
    timestamp_pb2.DESCRIPTOR.CopyToProto(ts)
    pool.Add(ts)
    fd = descriptor_pb2.FileDescriptorProto(name="test/odometry.proto", package="test", syntax="proto3",
                                            dependency=["google/protobuf/timestamp.proto"])
    msg = fd.message_type.add(name="Odometry")
    F = descriptor_pb2.FieldDescriptorProto
    msg.field.add(name="timestamp", number=1, type=F.TYPE_MESSAGE, type_name=".google.protobuf.Timestamp",
                  label=F.LABEL_OPTIONAL)
    msg.field.add(name="x", number=2, type=F.TYPE_DOUBLE, label=F.LABEL_OPTIONAL)
    msg.field.add(name="y", number=3, type=F.TYPE_DOUBLE, label=F.LABEL_OPTIONAL)
    msg.field.add(name="ranges", number=4, type=F.TYPE_DOUBLE, label=F.LABEL_REPEATED)
    pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("test.Odometry"))


def write_protobuf(path: Path, samples: list[tuple[int, float, float, list[float]]], topic: str = "/odom",
                   stamp_offset_ns: int = 0) -> None:
    """Odometry messages ``(log time ns, x, y, ranges)``; each ``timestamp`` is the log time plus the offset."""
    from mcap_protobuf.writer import Writer

    Odometry = odometry_class()
    with open(path, "wb") as f:
        writer = Writer(f)
        for ns, x, y, ranges in samples:
            stamp = ns + stamp_offset_ns
            m = Odometry(x=x, y=y, ranges=ranges)
            m.timestamp.seconds, m.timestamp.nanos = stamp // 10**9, stamp % 10**9
            writer.write_message(topic, m, log_time=ns, publish_time=ns)
        writer.finish()


def write_ros1(path: Path, samples: list[tuple[int, float, float]], topic: str = "/pose") -> None:
    """geometry_msgs/Point messages ``(log time ns, x, y)`` in ROS 1 encoding."""
    from mcap_ros1._vendor.genpy.dynamic import generate_dynamic
    from mcap_ros1.writer import Writer

    Point = generate_dynamic("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n")["geometry_msgs/Point"]
    with open(path, "wb") as f:
        writer = Writer(f)
        for ns, x, y in samples:
            writer.write_message(topic, Point(x=x, y=y, z=0.0), log_time=ns, publish_time=ns)
        writer.finish()
