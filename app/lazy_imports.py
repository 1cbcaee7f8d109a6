"""Libraries that one path alone needs, imported when that path first runs in a process.

pyarrow and pandas (batch jobs: pyarrow imports pandas at its first conversion) are tens of MB
of a worker's memory, which the quote and trip paths never use. Start-up does not import them;
a process's first batch job does, through `import_then_freeze` (the figures: docs/service.md,
"Memory"). (statsmodels, which calibrations need, is imported only by the CPU pool's process
that fits them.)

Start-up freezes what it made out of the garbage collector's full passes
(`app.main.tune_collector`), and so does each such import: such libraries are hundreds of
thousands of references, which every full pass would otherwise follow (18 to 27 ms a pass
instead of 2 to 4, the quotes' p99, with statsmodels and pandas). The freeze takes in whatever
else the process holds at that moment too (the caches' entries, the requests in flight): they
are still freed when their last reference goes, but garbage among them in reference cycles is
never collected. That happens only when a module was imported: after a process's first batch
job.
"""

from __future__ import annotations

import gc
import importlib
import sys
import threading

_lock = threading.Lock()
#: How many modules the process had when this module last froze it (0: never).
_modules_at_freeze = 0


def import_then_freeze(*names: str) -> None:
    """Import the modules `names` if this process has not (and what they import), then
    `freeze_new_modules`. Callers import them under their own names after it, which is then
    free; once they are imported, this is a lookup each."""
    for name in names:
        importlib.import_module(name)  # (waits for another thread importing it)
    freeze_new_modules()


def freeze_new_modules() -> None:
    """Freeze what the process holds out of the collector's full passes if it has imported a
    module since the last time: a path calls it after its work as well, for what its libraries
    import on their first use (pyarrow imports pandas at its first conversion). Otherwise a
    comparison of two counts."""
    global _modules_at_freeze
    if len(sys.modules) == _modules_at_freeze:
        return
    with _lock:
        gc.freeze()
        _modules_at_freeze = len(sys.modules)
