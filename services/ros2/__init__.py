"""ROS 2 on both sides of the stack without a ROS 2 install: the message types (rosbags' typestores with
vision_msgs registered, ``types``) and the one mapping core between the LCM types and ROS 2 messages
(``mapping``), used by ``services.tools.to_rosbag``, the bag dry run and the DDS bridge service."""
