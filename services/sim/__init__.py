"""Bus shell of the simulator (the core is sim.core.SimCore)."""

CLOCKS = ("lockstep", "realtime")
"""The simulator service's clocks (--clock; services/sim/__main__.py says what each does), lockstep first:
the default."""
