"""The shield/mux: decides who drives, enforces safety, and is the only publisher of ROBOT_CMD."""
