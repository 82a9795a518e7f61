"""Camera service: frames from an OpenCV source (V4L2 device, GStreamer/RTSP URL, video file) to CAMERA_IMAGE."""
