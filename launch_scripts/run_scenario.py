#!/usr/bin/env python3
"""Run one pvq scenario: every node in its own process, a bag, a summary and figures (no ``ros2 launch``).

    launch_scripts/run_scenario.py SCENARIO [--rtf X] [--out DIR] [--domain-id N] [--no-plots] [--dry-run]

The same as ``pvq run``. Started with another interpreter than the project's venv, it re-executes itself with
``.venv/bin/python`` (the ROS 2 wheels live there); run ``launch_scripts/setup.sh`` first on a fresh machine.
"""

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"


def main() -> int:
    if VENV_PYTHON.exists() and Path(sys.prefix).resolve() != (ROOT / ".venv").resolve():
        os.execv(str(VENV_PYTHON), [str(VENV_PYTHON), str(Path(__file__).resolve()), *sys.argv[1:]])
    if not VENV_PYTHON.exists():
        print(f"run_scenario.py: no {VENV_PYTHON}; run launch_scripts/setup.sh first", file=sys.stderr)
        return 2
    package_root = str(ROOT / "pvq_nodes")
    if package_root not in sys.path:
        sys.path.insert(0, package_root)
    from pvq_nodes.cli import main as pvq_main
    return pvq_main(["run", *sys.argv[1:]])


if __name__ == "__main__":
    sys.exit(main())
