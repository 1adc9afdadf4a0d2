"""Progress messages of the commands: one line each to stderr, flushed, so that they stand in order between
a run's other output. `Progress` is the type of the `progress=` and `log=` arguments that take them (a test
passes `list.append`); `say` is the one that prints."""
from __future__ import annotations

import sys
from typing import Callable

Progress = Callable[[str], None]


def say(msg: str) -> None:
    """Print `msg` as one line to stderr."""
    print(msg, file=sys.stderr, flush=True)
