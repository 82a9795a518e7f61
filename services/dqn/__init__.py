"""The centralized two-head double DQN controller (yaw rate and pitch rate)."""
