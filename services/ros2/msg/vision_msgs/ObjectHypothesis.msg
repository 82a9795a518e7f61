# vision_msgs 4.x (ros-perception/vision_msgs, branch ros2; the Humble and Jazzy releases): not in rosbags' typestores nor on PyPI
string class_id
float64 score
