"""Progress bars for long work (trials, stages, frames, with rate and ETA) from tqdm, shown only when
stderr is a terminal: logs and CI output stay clean."""
from __future__ import annotations

import sys

from tqdm import tqdm


def progress_bar(total: int, desc: str, unit: str = "it") -> tqdm:
    return tqdm(total=total, desc=desc, unit=unit, disable=not sys.stderr.isatty(), dynamic_ncols=True,
                smoothing=0.1)
