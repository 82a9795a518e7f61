"""The live ROS 2 bridge: LCM channels out on DDS with ROS 2 type and topic names, and, when asked, a ROS 2
camera, odometry and depth driver's topics in as the stack's inputs. No ROS 2 install: Cyclone DDS."""
