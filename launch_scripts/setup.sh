#!/usr/bin/env bash
# One-command, idempotent set-up of pvq on a fresh machine (Debian 12 / Python 3.11, as root or with the
# system tools already present). Re-running it when nothing changed takes about a second.
#
#   launch_scripts/setup.sh          runtime: .venv, pinned wheels, colcon build of the workspace, `pvq`
#   launch_scripts/setup.sh --test   the same plus the test-only dependencies (oracles, pytest, hypothesis)
#
# What it does, each step skipped when its inputs did not change:
#   1. system tools (cmake, g++, python3.11 venv) with apt-get when missing;
#   2. .venv with the pinned requirements;
#   3. the ROS wheels' CMake-export defect fixed (their exported include dirs name the wheel builder's paths);
#   4. colcon build of ros2_ws (pvq_msgs interface package, pvq_nodes ament_python package);
#   5. the venv made to find the workspace (a .pth file) and a `pvq` command in .venv/bin.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
WS="$ROOT/ros2_ws"
STAMPS="$VENV/.pvq-stamps"
WITH_TEST=0
QUIET=0
for arg in "$@"; do
  case "$arg" in
    --test) WITH_TEST=1 ;;
    --quiet) QUIET=1 ;;
    -h|--help) sed -n '2,14p' "$0"; exit 0 ;;
    *) echo "setup.sh: unknown option '$arg' (use --test, --quiet)" >&2; exit 2 ;;
  esac
done

say() { [ "$QUIET" = 1 ] || echo "pvq setup: $*" >&2; }
# a slow step is said even with --quiet, so that a first run is not minutes of silence
DID_WORK=0
step() { DID_WORK=1; echo "pvq setup: $*" >&2; }
# pip's "Location ... is ignored" lines are this machine's index configuration (folders it names that do not
# exist), not errors: they are counted, not shown
quiet_pip() {  # quiet_pip ARGS...: pip, its noise filtered; returns pip's status
  local hidden status
  hidden="$(mktemp)"
  set +e
  "$VENV/bin/python" -m pip "$@" 2>&1 | awk -v out="$hidden" '
    /^WARNING: Location .* is ignored: it is neither a file nor a directory\.$/ { n++; next }
    { print > "/dev/stderr" }
    END { print n + 0 > out }'
  status="${PIPESTATUS[0]}"
  set -e
  [ "$(cat "$hidden" 2>/dev/null || echo 0)" = 0 ] ||
    say "($(cat "$hidden") lines of pip's 'Location ... is ignored' notes hidden: this machine's index configuration)"
  rm -f "$hidden"
  return "$status"
}
STARTED=$SECONDS
die() { echo "pvq setup: error: $*" >&2; exit 1; }
hash_of() { cat "$@" 2>/dev/null | sha256sum | cut -d' ' -f1; }

# ---- 1. system tools ------------------------------------------------------------------------------
find_python() {
  for cand in python3.11 python3; do
    if command -v "$cand" >/dev/null 2>&1 &&
       "$cand" -c 'import sys, venv; sys.exit(0 if sys.version_info[:2] == (3, 11) else 1)' 2>/dev/null; then
      command -v "$cand"; return 0
    fi
  done
  return 1
}

missing=()
command -v cmake >/dev/null 2>&1 || missing+=(cmake)
command -v g++ >/dev/null 2>&1 || missing+=(g++)
command -v make >/dev/null 2>&1 || missing+=(make)
PY="$(find_python || true)"
[ -n "$PY" ] || missing+=(python3.11 python3.11-venv python3.11-dev)
if [ "${#missing[@]}" -gt 0 ]; then
  if [ "$(id -u)" != 0 ]; then
    die "missing system packages: ${missing[*]}; install them (apt-get install ${missing[*]}) or run as root"
  fi
  step "installing system packages: ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >/dev/null
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  PY="$(find_python)" || die "no Python 3.11 after installing it (the ROS 2 Kilted wheels are built for CPython 3.11)"
fi

# Optional: `ip` (iproute2) and `nft` (nftables) for the test hosts in network namespaces
# (faults.network, tests marked netns; docs/multi-host.md). Installed only as root; never fatal.
net_missing=()
command -v ip >/dev/null 2>&1 || PATH="$PATH:/usr/sbin:/sbin" command -v ip >/dev/null 2>&1 || net_missing+=(iproute2)
command -v nft >/dev/null 2>&1 || PATH="$PATH:/usr/sbin:/sbin" command -v nft >/dev/null 2>&1 || net_missing+=(nftables)
if [ "${#net_missing[@]}" -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    say "installing ${net_missing[*]} (network-namespace test hosts)"
    export DEBIAN_FRONTEND=noninteractive
    { apt-get update -qq >/dev/null && apt-get install -y -qq --no-install-recommends "${net_missing[@]}" >/dev/null; } \
      || say "warning: could not install ${net_missing[*]}; runs with faults.network and netns tests will be unavailable"
  else
    say "note: ${net_missing[*]} missing (needs root to install); runs with faults.network and netns tests unavailable"
  fi
fi

# Tests only: Debian's chromium and its chromedriver, for the web HMI's browser tests (tests marked browser).
# Installed only as root; never fatal (the browser tests are skipped, saying why).
if [ "$WITH_TEST" = 1 ] && ! { command -v chromium >/dev/null 2>&1 && command -v chromedriver >/dev/null 2>&1; }; then
  if [ "$(id -u)" = 0 ]; then
    say "installing chromium and chromium-driver (the HMI's browser tests)"
    export DEBIAN_FRONTEND=noninteractive
    { apt-get update -qq >/dev/null && apt-get install -y -qq --no-install-recommends chromium chromium-driver \
        >/dev/null; } || say "warning: could not install chromium; the HMI's browser tests will be skipped"
  else
    say "note: chromium / chromedriver missing (needs root to install); the HMI's browser tests will be skipped"
  fi
fi

# ---- 2. virtual environment with pinned requirements ----------------------------------------------
if [ ! -x "$VENV/bin/python" ]; then
  step "creating $VENV with $PY"
  "$PY" -m venv "$VENV"
fi
mkdir -p "$STAMPS"
req_files=("$ROOT/requirements.txt")
[ "$WITH_TEST" = 1 ] && req_files+=("$ROOT/requirements-test.txt")
for req in "${req_files[@]}"; do
  name="$(basename "$req")"
  want="$(hash_of "$req")"
  if [ "$(cat "$STAMPS/$name" 2>/dev/null)" != "$want" ]; then
    step "installing $(basename "$req") into .venv (a few minutes on a fresh machine)"
    quiet_pip install -q --disable-pip-version-check --no-input -r "$req" || die "pip could not install $req"
    echo "$want" > "$STAMPS/$name"
  fi
done

# ---- 3. the wheels' CMake-export defect -----------------------------------------------------------
# Every message package's exported rosidl_generator_py target names the include directories of the machine
# that built the wheels; CMake refuses a dependency on such a target. Point them at this interpreter's.
py_include="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
np_include="$("$VENV/bin/python" -c 'import numpy; print(numpy.get_include())')"
mapfile -t broken < <(grep -l '/opt/python/cp311-cp311' "$VENV"/share/*/cmake/export_*__rosidl_generator_pyExport.cmake 2>/dev/null || true)
if [ "${#broken[@]}" -gt 0 ]; then
  say "fixing the CMake exports of ${#broken[@]} ROS message packages"
  sed -i \
    -e "s#/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include#${np_include}#g" \
    -e "s#/opt/python/cp311-cp311/include/python3.11#${py_include}#g" \
    "${broken[@]}"
fi

# ---- 4. colcon build of the workspace ---------------------------------------------------------------
ws_inputs=("$ROOT"/msgs_schemas/pvq_msgs/CMakeLists.txt "$ROOT"/msgs_schemas/pvq_msgs/package.xml
           "$ROOT"/msgs_schemas/pvq_msgs/msg/*.msg "$ROOT"/msgs_schemas/pvq_msgs/srv/*.srv
           "$ROOT"/pvq_nodes/setup.py "$ROOT"/pvq_nodes/setup.cfg "$ROOT"/pvq_nodes/package.xml)
want="$(hash_of "${ws_inputs[@]}")"
if [ "$(cat "$STAMPS/colcon" 2>/dev/null)" != "$want" ] || [ ! -d "$WS/install/pvq_msgs" ]; then
  step "building the colcon workspace ros2_ws (about a minute)"
  (
    cd "$WS"
    export PATH="$VENV/bin:$PATH"
    export CMAKE_PREFIX_PATH="$VENV" AMENT_PREFIX_PATH="$VENV"
    unset PYTHONPATH
    "$VENV/bin/colcon" --log-base "$WS/log" build --base-paths "$WS/src" --build-base "$WS/build" \
      --install-base "$WS/install" --symlink-install \
      --cmake-args -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF \
      > "$STAMPS/colcon.log" 2>&1
  ) || { tail -n 40 "$STAMPS/colcon.log" >&2; die "colcon build failed (full log: $STAMPS/colcon.log)"; }
  echo "$want" > "$STAMPS/colcon"
fi

# ---- 5. make the venv find the workspace, and the pvq command -----------------------------------------
site="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
msgs_site="$WS/install/pvq_msgs/lib/python3.11/site-packages"
# pvq_workspace.pth is processed before ros_wheels_bootstrapper.pth (alphabetical order): it puts the sources
# and the built messages on sys.path and extends LD_LIBRARY_PATH / AMENT_PREFIX_PATH, so the bootstrapper's
# re-exec hands the workspace on to every Python process of the venv (nodes, tests, the pvq command).
write_if_changed() {  # write_if_changed FILE < content
  local tmp="$1.tmp"; cat > "$tmp"
  if cmp -s "$tmp" "$1" 2>/dev/null; then rm -f "$tmp"; else mv "$tmp" "$1"; fi
}
write_if_changed "$site/_pvq_workspace_env.py" <<EOF
"""Written by launch_scripts/setup.sh: the pvq workspace's paths for every process of this venv."""
import os

def _prepend(var, *paths):
    parts = [p for p in os.environ.get(var, "").split(os.pathsep) if p]
    os.environ[var] = os.pathsep.join([p for p in paths if p not in parts] + parts)

_prepend("LD_LIBRARY_PATH", "$WS/install/pvq_msgs/lib")
_prepend("AMENT_PREFIX_PATH", "$WS/install/pvq_nodes", "$WS/install/pvq_msgs", "$VENV")
EOF
write_if_changed "$site/pvq_workspace.pth" <<EOF
$ROOT/pvq_nodes
$msgs_site
import _pvq_workspace_env
EOF
write_if_changed "$VENV/bin/pvq" <<EOF
#!$VENV/bin/python
from pvq_nodes.cli import run
run()
EOF
chmod +x "$VENV/bin/pvq"

# A quick check that the whole chain works: rclpy imports with its middleware and the built messages load.
if [ "$(cat "$STAMPS/check" 2>/dev/null)" != "$want$(hash_of "${req_files[@]}")" ]; then
  "$VENV/bin/python" -c 'import rclpy, casadi, pvq_msgs.msg, pvq_msgs.srv, pvq_nodes' \
    || die "the environment does not import (rclpy, casadi, pvq_msgs, pvq_nodes)"
  echo "$want$(hash_of "${req_files[@]}")" > "$STAMPS/check"
fi
if [ "$DID_WORK" = 1 ]; then step "ready in $((SECONDS - STARTED)) s: $VENV/bin/pvq"; else say "ready: $VENV/bin/pvq"; fi
