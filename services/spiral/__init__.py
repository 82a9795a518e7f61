"""Spiral search: re-acquire a lost target, starting toward the side where it was last seen."""
