"""Bus shell of the simulator (the core is sim.core.SimCore)."""
