"""The ending every command-line tool shares: a bad input file, folder or value is one line naming it and
exit status 2 (as the services end on a configuration error), Ctrl-C ends quietly with 130. A bug
still shows its traceback: only the input errors below are caught."""
from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from services.runtime.modelfile import ModelFileError


class OneLineParser(argparse.ArgumentParser):
    """A bad flag or value: one line naming it (with the valid values for a choice), not the whole usage.
    Flags are taken only whole: on a robot's command line `--frame 100` must not become `--frames 100`."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        name = self.prog.split()[-1].split(".")[-1]  # "python -m services.pid" -> "pid"
        self.exit(2, f"{name}: {message} (see --help)\n")


class UsageError(ValueError):
    """A tool's input it cannot use; the message is the one line to print."""


INPUT_ERRORS = (UsageError, ModelFileError, FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError)
"""What a user's input causes: the one-line endings."""


def run_tool(main: Callable[[], int], prog: str) -> int:
    """``raise SystemExit(run_tool(main, "name"))`` in a tool's ``__main__`` block."""
    try:
        return main()
    except INPUT_ERRORS as exc:
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"{prog}: {text}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def missing_file(path, what: str = "lcm-log") -> str | None:
    """Why ``path`` is not a file to read (one phrase: no such file, or a folder), or None when it is one."""
    from pathlib import Path

    path = Path(path)
    if path.is_dir():
        return f"{path}: is a folder, not an {what}"
    return None if path.is_file() else f"{path}: no such file"
