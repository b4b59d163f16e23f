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
stamp_of() { cat "$ROOT/requirements.txt" "$ROOT/setup.py" "$ROOT/setup.cfg" "$ROOT/package.xml" | sha256sum | cut -d' ' -f1; }
if [ ! -x "$VENV/bin/python" ]; then
  py=$(pick_python)
  echo "bootstrap: creating $VENV with $py"
  "$py" -m venv "$VENV"
fi
stamp=$(stamp_of)
if [ "$(cat "$VENV/.quad_stability_stamp" 2>/dev/null)" != "$stamp" ]; then
  echo "bootstrap: installing dependencies into $VENV (pybullet builds from source the first time: about 4 minutes)"
  "$VENV/bin/python" -m pip install --quiet --upgrade pip
  "$VENV/bin/python" -m pip install --quiet -r "$ROOT/requirements.txt"
  echo "$stamp" > "$VENV/.quad_stability_stamp.pending"
fi
# The package itself: reinstalled every time (a few seconds) so that the
# lib/quad_stability executables and share/ files match the checkout.
"$VENV/bin/python" -m pip install --quiet --no-deps --no-build-isolation "$ROOT"
[ -f "$VENV/.quad_stability_stamp.pending" ] && mv "$VENV/.quad_stability_stamp.pending" "$VENV/.quad_stability_stamp"
export PATH="$VENV/bin:$PATH"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(( ($$ % 100) + 100 ))}
PY="$VENV/bin/python"
