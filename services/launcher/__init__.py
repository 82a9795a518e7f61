"""Launcher and supervisor: starts the declarative process list, restarts crashes, records, reports."""
