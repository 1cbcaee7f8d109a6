"""Libraries that one path alone needs, imported when that path first runs in a process.

pyarrow (batch jobs) and statsmodels with pandas (calibrations) are about 80 MB of a worker's
memory, which the quote and trip paths never use; start-up does not import them, the first
batch job or calibration of a process does, through `import_then_freeze` (the figures:
docs/service.md, "Memory").

Start-up freezes what it made out of the garbage collector's full passes
(`app.main.tune_collector`), and so does each such import: statsmodels and pandas are 265,000
references, which every full pass would otherwise follow (18 to 27 ms a pass instead of 2 to 4,
the quotes' p99). The freeze takes in whatever else the process holds at that moment too (the
caches' entries, the requests in flight): they are still freed when their last reference goes,
but garbage among them in reference cycles is never collected. That happens once per library
per process.
"""

from __future__ import annotations

import gc
import importlib
import threading

_imported: set[str] = set()
_lock = threading.Lock()


def import_then_freeze(*names: str) -> None:
    """Import the modules `names` that this process has not imported yet (and what they
    import), then freeze what the process holds out of the collector's full passes. Once they
    are imported, a set lookup each. Callers import them under their own names after it, which
    is then free."""
    if _imported.issuperset(names):
        return
    with _lock:
        for name in names:
            if name not in _imported:
                importlib.import_module(name)
                _imported.add(name)
        gc.freeze()
