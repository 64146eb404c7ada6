"""Make the ``pvq_nodes`` package and the ``tests`` helper modules (``from tests.system.helpers import ...``)
importable from the source tree, also under a bare ``pytest``; the shared helper modules get pytest's assertion
messages (as test modules do). The test process and everything it starts use pvq's Fast DDS profile, as pvq's own
processes do (:func:`pvq_nodes.process.contract.use_pvq_profile`): the in-process probes are DDS participants too."""

import sys
from pathlib import Path

import pytest

pytest.register_assert_rewrite("tests.system.helpers", "tests.core.scenario_helpers")

_REPO = Path(__file__).resolve().parents[1]
_PKG_ROOT = _REPO / "pvq_nodes"
if str(_PKG_ROOT) not in sys.path:
    sys.path.insert(0, str(_PKG_ROOT))
if str(_REPO) not in sys.path:  # (``python -m pytest`` from the repo has it already, as the working directory)
    sys.path.append(str(_REPO))

from pvq_nodes.process.contract import use_pvq_profile  # noqa: E402  (needs the path above)

use_pvq_profile()


def pytest_sessionfinish(session, exitstatus):
    """The node processes the tests start leave without DDS teardown: remove their dead processes'
    shared-memory files (pvq_nodes.process.shm), as the launcher does after each run."""
    from pvq_nodes.process.shm import remove_dead_segments

    remove_dead_segments()
