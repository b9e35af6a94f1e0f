"""Suite-wide setup: the shared laboratory data sits beside the repository.

Tests run against the installed package (not necessarily an editable one),
so tell the engine where ../shared/data is, seen from this file; worker
processes started by the service tests inherit the variable.
"""

import os
from pathlib import Path

_shared = Path(__file__).resolve().parent.parent.parent / "shared" / "data"
if _shared.is_dir():
    os.environ.setdefault("FLOCLAB_SHARED_DATA", str(_shared))
