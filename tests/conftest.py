"""Suite-wide setup (the laboratory series is package data).

Workers warm the engine up before their first claim (settings.warmup): worth
it in service, but a few seconds per spawned worker here, where most jobs are
the test-sleep plugin. The warm-up itself is tested where it is passed
explicitly (test_workers_warmup.py, test_workers_dask.py).
"""

import os

os.environ.setdefault("FLOCLAB_WARMUP", "")
