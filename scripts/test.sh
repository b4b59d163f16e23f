#!/usr/bin/env bash
# Runs the whole test suite (bootstraps .venv first). Extra arguments go to pytest.
source "$(dirname "${BASH_SOURCE[0]}")/bootstrap.sh"
cd "$ROOT"
exec "$PY" -m pytest -p no:cacheprovider "$@"
