#!/usr/bin/env bash
# The bridge against a real ROS 2 node (not in CI): installs the ROS 2 Jazzy rclpy wheels from PyPI
# (ros-rclpy 7.1, rmw Fast DDS) into a venv of their own, runs/rclpy-venv (the wheels' start-up hook never
# enters the project's .venv), then, inside the isolated bus: the bridge with --ros-in, an LCM side sending
# ROBOT_CMD at 25 Hz and counting CAMERA_IMAGE, and an rclpy node counting /cmd_vel (and its yaw sign) and
# publishing 20 Images. Prints both sides' counts.
#
#   deploy/check-rclpy.sh
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
"$root/deploy/setup-env.sh"
ros_venv="$root/runs/rclpy-venv"
if [ ! -x "$ros_venv/bin/python" ]; then
    python3 -m venv "$ros_venv"
    # the Jazzy set (the newer wheels on PyPI are the next distribution's and do not mix with it)
    "$ros_venv/bin/pip" install -q "ros-rclpy==7.1.*" "ros-geometry-msgs==5.3.*" "ros-sensor-msgs==5.3.*" \
        "ros-rmw-fastrtps-cpp==8.4.*" "ros-service-msgs==2.0.*" "ros-rosidl-default-runtime==1.6.*"
fi
inner='set -e
export CYCLONEDDS_URI="file://'"$root"'/deploy/cyclonedds.xml"
"'"$root"'/.venv/bin/python" -m services.bridge --ros-in true --log-level WARNING --duration-s 16 &
bridge=$!
sleep 3
"'"$root"'/.venv/bin/python" "'"$root"'/deploy/rclpy/lcm_side.py" 11 &
lcm_side=$!
env -i PATH=/usr/bin:/bin HOME="$HOME" "'"$ros_venv"'/bin/python" "'"$root"'/deploy/rclpy/peer.py" 20
wait $lcm_side
wait $bridge'
exec "$root/deploy/isolated-bus.sh" bash -c "$inner"
