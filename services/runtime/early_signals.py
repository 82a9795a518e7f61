"""A signal during a command's start ends it at once, in one line: installed before anything heavy is imported
(this module imports only os and signal), so that the interpreter's imports, which take seconds on a loaded
machine, are covered too."""
import os
import signal


def exit_at_once_on_signal(prog: str) -> None:
    """Until a run has begun (imports and checks: nothing started, nothing to report), SIGINT, SIGTERM or
    SIGHUP ends the process at once with one line and status 128 + its number (130, 143, 129), not a
    traceback from the import it interrupted. The run installs its own handlers once it has something to stop."""
    stderr = os.dup(2)  # the terminal's stderr, even while a check points fd 2 at /dev/null (an import's C banner)

    def handler(signum, _frame):
        os.write(stderr, f"{prog}: stopped by {signal.Signals(signum).name} while starting; nothing had started\n".encode())
        os._exit(128 + signum)

    stops = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    for sig in stops:
        signal.signal(sig, handler)
    # the start scripts block these until now (deploy/start-sim.sh): one that came meanwhile is pending, and is
    # delivered here, to this handler; the run's children inherit the mask as it is from now on
    signal.pthread_sigmask(signal.SIG_UNBLOCK, stops)
