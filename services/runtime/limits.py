"""The robot's command envelope, one owner for every service that proposes or bounds a command (PID,
DQN action levels, mux saturation): the yaw and pitch rates the controllers may ask for, and the
forward speed. A service narrows them with its own flags; the defaults are these."""
from __future__ import annotations

RATE_MAX_RAD_S = 0.5
"""Largest yaw or pitch rate command [rad/s] (the paper's action range for both Q heads)."""
SPEED_MAX_M_S = 1.0
"""Largest forward speed command [m/s] (the simulator's top speed assumption: sim/README.md)."""
