#!/usr/bin/env bash
# The test command: sets everything up (first run: a few minutes) and runs the default test suite.
#   launch_scripts/test.sh                 default suite (what CI runs)
#   launch_scripts/test.sh -m slow         only the long runs
#   launch_scripts/test.sh -m "slow or not slow"   everything
# Extra arguments go to pytest.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/launch_scripts/setup.sh" --test --quiet
cd "$ROOT"
set +e
"$ROOT/.venv/bin/python" -m pytest "$@"
rc=$?
set -e
if [ "$rc" = 5 ]; then
  echo "pvq tests: pytest collected no tests for this selection" >&2
fi
exit "$rc"
