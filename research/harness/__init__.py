"""The stack's cores in one process (no bus) and the gymnasium environment on them."""
