"""The LCM side of deploy/check-rclpy.sh (the project's venv): publishes ROBOT_CMD (+0.2 rad/s yaw) at 25 Hz
for the bridge to send to ROS 2, and counts the CAMERA_IMAGE frames the bridge brings
back from the rclpy node; one JSON line at the end."""
import json
import sys
import time

import aquatrack
from services.runtime import channels as ch
from services.runtime.bus import Bus

seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
bus = Bus()
frames = []
bus.subscribe(ch.CAMERA_IMAGE, frames.append)
sent = 0
t0 = time.monotonic()
while time.monotonic() - t0 < seconds:
    cmd = aquatrack.robot_cmd_t()
    cmd.utime, cmd.frame_seq, cmd.speed_m_s, cmd.yaw_rate_rad_s = int(time.time() * 1e6), -1, 0.5, 0.2
    bus.publish(ch.ROBOT_CMD, cmd)
    sent += 1
    t_next = time.monotonic() + 0.04
    while bus.handle(max(0.0, t_next - time.monotonic())):
        pass
print(json.dumps({"lcm_sent": sent, "camera_frames_from_ros2": len(frames),
                  "sizes": sorted({(f.width, f.height) for f in frames})}), flush=True)
