"""PID controllers: forward speed from the target box area, yaw and pitch rates from the box centre."""
