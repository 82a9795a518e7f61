"""The rclpy side of deploy/check-rclpy.sh (run by the ROS wheels' own venv, never the project's): counts
/cmd_vel (TwistStamped) from the bridge, publishes N rgb8 Images on /camera/image_raw
(sensor-data QoS), and prints one JSON line of what it saw."""
import json
import sys
import time

import rclpy
from geometry_msgs.msg import TwistStamped
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

N = int(sys.argv[1]) if len(sys.argv) > 1 else 20
rclpy.init()
node = rclpy.create_node("aquatrack_check")
got = {"cmd_vel": 0, "yaw_sign_ok": None}


def on_cmd(msg):
    got["cmd_vel"] += 1
    got["yaw_sign_ok"] = msg.twist.angular.z < 0  # the LCM side sends +0.2 rad/s yaw: a right turn


node.create_subscription(TwistStamped, "/cmd_vel", on_cmd, 10)
pub = node.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
t_end = time.monotonic() + 4.0
while time.monotonic() < t_end:
    rclpy.spin_once(node, timeout_sec=0.05)
for k in range(N):
    img = Image()
    img.header.stamp = node.get_clock().now().to_msg()
    img.header.frame_id = "camera_optical"
    img.height, img.width, img.encoding, img.step = 240, 320, "rgb8", 960
    img.data = bytes([k % 256]) * (240 * 960)
    pub.publish(img)
    t_next = time.monotonic() + 0.04
    while time.monotonic() < t_next:
        rclpy.spin_once(node, timeout_sec=0.01)
t_end = time.monotonic() + 2.0
while time.monotonic() < t_end:
    rclpy.spin_once(node, timeout_sec=0.05)
print(json.dumps({"rclpy_received": got, "images_sent": N}), flush=True)
node.destroy_node()
rclpy.shutdown()
