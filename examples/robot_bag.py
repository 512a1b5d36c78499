"""Write examples/robot_bag.mcap: a recording as a ROS 2 robot writes it, for `stlc check`.

    python examples/robot_bag.py [--force]

A mobile robot patrols a corridor for 30 s: geometry_msgs/msg/PoseStamped on /robot/pose at
10 Hz and a battery voltage (sensor_msgs/msg/BatteryState, cut to its voltage) on /battery at
1 Hz, CDR-encoded with ROS 2 message definitions, written with mcap-ros2-support as rosbag2
writes its MCAP storage. specs/robot_bag.stl binds its signals to these fields. The motion is
deterministic (no random draws): the robot drives between x = 0.5 and x = 4.5 m along y = 0.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from mcap_ros2.writer import Writer

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.support.foreign import POSE_STAMPED, pose  # noqa: E402

OUT = ROOT / "examples" / "robot_bag.mcap"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--force", action="store_true", help="overwrite an existing file")
    args = parser.parse_args()
    if OUT.exists() and not args.force:
        sys.exit(f"{OUT} exists; pass --force to overwrite it")
    with open(OUT, "wb") as f:
        writer = Writer(f, chunk_size=16_384)
        poses = writer.register_msgdef("geometry_msgs/msg/PoseStamped", POSE_STAMPED)
        battery = writer.register_msgdef("sensor_msgs/msg/BatteryState", "float32 voltage")
        for k in range(301):  # 30 s at 10 Hz
            ns = k * 100_000_000
            x = 2.5 - 2.0 * math.cos(2 * math.pi * k / 100)  # 0.5 .. 4.5 m, a lap every 10 s
            y = 0.2 * math.sin(2 * math.pi * k / 37)
            writer.write_message("/robot/pose", poses, pose(ns, x, y), log_time=ns, publish_time=ns)
            if k % 10 == 0:
                writer.write_message("/battery", battery, {"voltage": 12.6 - 0.01 * k}, log_time=ns, publish_time=ns)
        writer.finish()
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
