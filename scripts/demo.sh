#!/usr/bin/env bash
# The main job: the headless demo (bootstraps .venv first). Extra arguments go to the demo.
source "$(dirname "${BASH_SOURCE[0]}")/bootstrap.sh"
cd "$ROOT"
exec "$PY" -m quad_stability_sim.demo "$@"
