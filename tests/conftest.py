"""Make the ``pvq_nodes`` package importable from the source tree."""

import sys
from pathlib import Path

_PKG_ROOT = Path(__file__).resolve().parents[1] / "pvq_nodes"
if str(_PKG_ROOT) not in sys.path:
    sys.path.insert(0, str(_PKG_ROOT))
