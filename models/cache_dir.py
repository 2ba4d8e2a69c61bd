"""Where the models keep what they compute once per structure (the modal
reduction, models.reduced; the resonance record, models.resonances):
``$RAILQUAKE_CACHE``, else ``$XDG_CACHE_HOME/railquake`` or
``~/.cache/railquake``."""
from __future__ import annotations

import os
from pathlib import Path

CACHE = Path(os.environ.get("RAILQUAKE_CACHE")
             or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "railquake")
