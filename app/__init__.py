"""The pricing service: a REST API around `models`, with its persistence."""

import os

# Batch jobs read trip logs with pyarrow. Its default allocator (mimalloc) kept the buffers
# that the reading thread had freed; the C library's gives them back. Measured on 10M-row
# logs: 40 to 55 MB less peak memory per job, and no slower. pyarrow reads this when it
# first allocates, so it is set before any pyarrow import here; an operator's setting wins.
os.environ.setdefault("ARROW_DEFAULT_MEMORY_POOL", "system")
