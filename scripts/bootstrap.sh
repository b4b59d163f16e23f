# Sourced by demo.sh and test.sh: makes .venv inside the checkout (once), installs
# requirements.txt and this package into it, and keeps ROS traffic on this host.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
VENV="$ROOT/.venv"
pick_python() {
  for py in "${PYTHON:-}" python3 python3.11 python3.12 python3.13; do
    [ -n "$py" ] || continue
    command -v "$py" >/dev/null 2>&1 || continue
    if "$py" -c 'import sys; sys.exit(0 if (3, 11) <= sys.version_info[:2] <= (3, 13) else 1)' 2>/dev/null; then
      echo "$py"; return 0
    fi
  done
  echo "bootstrap: need CPython 3.11, 3.12 or 3.13 (the ROS 2 Jazzy wheels exist for these)" >&2
  return 1
}
stamp_of() { cat "$ROOT/requirements.txt" "$ROOT/requirements-interfaces.txt" "$ROOT/setup.py" "$ROOT/setup.cfg" \
  "$ROOT/package.xml" | sha256sum | cut -d' ' -f1; }
interfaces_stamp_of() { cat "$1"/CMakeLists.txt "$1"/package.xml "$1"/msg/*.msg | sha256sum | cut -d' ' -f1; }
# The interface packages (quad_stability_msgs: the joint-drive command; interfaces/tf2_msgs: /tf's
# message where no ROS install provides it) are ament_cmake packages: built with the rosidl wheels
# and cmake and installed into the venv prefix, where the ROS wheels keep their own libraries,
# Python modules and share/ files, so nothing else needs setting at run time.
build_interface() {
  local name=$1 src=$2 build="$VENV/build/$1"
  echo "bootstrap: building $name into $VENV (cmake, about 15 s)"
  rm -rf "$build" && mkdir -p "$build"
  if ! (cd "$build" && AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV" cmake "$src" \
          -DCMAKE_INSTALL_PREFIX="$VENV" -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF \
          -DQUAD_STABILITY_FIX_WHEEL_PYTHON_INCLUDES=ON && make -j2 && make install) > "$build.log" 2>&1; then
    echo "bootstrap: building $name failed; the build log:" >&2
    tail -40 "$build.log" >&2
    return 1
  fi
}
if [ ! -x "$VENV/bin/python" ]; then
  py=$(pick_python)
  echo "bootstrap: creating $VENV with $py"
  "$py" -m venv "$VENV"
fi
stamp=$(stamp_of)
if [ "$(cat "$VENV/.quad_stability_stamp" 2>/dev/null)" != "$stamp" ]; then
  echo "bootstrap: installing dependencies into $VENV (pybullet builds from source the first time: about 4 minutes)"
  "$VENV/bin/python" -m pip install --quiet --upgrade pip
  "$VENV/bin/python" -m pip install --quiet -r "$ROOT/requirements.txt" -r "$ROOT/requirements-interfaces.txt"
  echo "$stamp" > "$VENV/.quad_stability_stamp.pending"
fi
istamp=$(interfaces_stamp_of "$ROOT/quad_stability_msgs")
if [ "$(cat "$VENV/.quad_stability_msgs_stamp" 2>/dev/null)" != "$istamp" ]; then
  build_interface quad_stability_msgs "$ROOT/quad_stability_msgs"
  echo "$istamp" > "$VENV/.quad_stability_msgs_stamp"
fi
# tf2_msgs: a ROS install's own is used when importable (its stamp absent: not built here);
# ours is built once, and again only when its sources change.
tstamp=$(interfaces_stamp_of "$ROOT/interfaces/tf2_msgs")
if [ -f "$VENV/.tf2_msgs_stamp" ] || ! "$VENV/bin/python" -c \
    'import importlib.util, sys; sys.exit(importlib.util.find_spec("tf2_msgs") is None)' 2>/dev/null; then
  if [ "$(cat "$VENV/.tf2_msgs_stamp" 2>/dev/null)" != "$tstamp" ]; then
    build_interface tf2_msgs "$ROOT/interfaces/tf2_msgs"
    echo "$tstamp" > "$VENV/.tf2_msgs_stamp"
  fi
fi
# The package itself: reinstalled every time (a few seconds) so that the
# lib/quad_stability executables and share/ files match the checkout.
"$VENV/bin/python" -m pip install --quiet --no-deps --no-build-isolation "$ROOT"
[ -f "$VENV/.quad_stability_stamp.pending" ] && mv "$VENV/.quad_stability_stamp.pending" "$VENV/.quad_stability_stamp"
export PATH="$VENV/bin:$PATH"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(( ($$ % 100) + 100 ))}
PY="$VENV/bin/python"
