"""Suite-wide set-up.

* Puts ``tests/`` on ``sys.path``: a test module in any subfolder imports the helpers shared by
  the whole suite (``from helpers import ...``; ``tests/helpers.py``).
* Points SB3's default logger folder (``SB3_LOGDIR``) into pytest's temporary directory: an SB3
  model built without ``tensorboard_log`` otherwise leaves an ``SB3-<date>`` folder in the
  system's temp dir on every ``learn``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

_HERE = str(Path(__file__).resolve().parent)
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)


@pytest.fixture(autouse=True, scope="session")
def _sb3_logdir(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("SB3_LOGDIR", str(tmp_path_factory.mktemp("sb3_logs")))
    yield
    mp.undo()
