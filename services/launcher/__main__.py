"""``python -m services.launcher``: a signal before the run has begun ends it in one line (the imports and the
checks take seconds), then services.launcher.cli runs the stack. deploy/start-sim.sh and start-robot.sh start
Python without its site packages (-S), so that a signal during their import (the slowest part of Python's own
start) meets this handler, not the interpreter's fatal error; they are added once it is in place."""
import sys

from services.runtime.early_signals import exit_at_once_on_signal

if __name__ == "__main__":
    exit_at_once_on_signal("launcher")
    if sys.flags.no_site:
        import site

        site.main()
    from services.launcher.cli import main

    raise SystemExit(main())
