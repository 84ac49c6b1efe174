"""Puts ``tests/`` on ``sys.path``: a test module in any subfolder imports the helpers shared by
the whole suite (``from helpers import ...``; ``tests/helpers.py``)."""

from __future__ import annotations

import sys
from pathlib import Path

_HERE = str(Path(__file__).resolve().parent)
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)
