# vision_msgs 4.x (ros-perception/vision_msgs, branch ros2; the Humble and Jazzy releases): not in rosbags' typestores nor on PyPI
vision_msgs/Point2D position
float64 theta
