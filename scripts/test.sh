#!/usr/bin/env bash
# Runs the whole test suite (bootstraps .venv first). Extra arguments go to pytest.
# Three passes: the tests that run in this process alone on pytest-xdist workers, one per
# core (QUAD_STABILITY_TEST_JOBS to change it), then those marked `serial` (they start
# processes or measure wall time: test/conftest.py) one at a time, then the `isolated` ones
# (serial, in a pytest process of their own). It fails if any pass fails.
source "$(dirname "${BASH_SOURCE[0]}")/bootstrap.sh"
cd "$ROOT"
set +e  # bootstrap.sh's -e: every pass runs whatever the one before gives
jobs=${QUAD_STABILITY_TEST_JOBS:-$(nproc)}
status=0
for pass in parallel serial isolated; do
  if [ "$pass" = parallel ]; then
    args=(-m "not serial"); [ "$jobs" -gt 1 ] && args+=(-n "$jobs")
  elif [ "$pass" = serial ]; then
    args=(-m "serial and not isolated")
  else
    args=(-m isolated)  # serial tests that need a pytest process of their own (test/conftest.py)
  fi
  echo "== scripts/test.sh: the $pass tests"
  "$PY" -m pytest -p no:cacheprovider "${args[@]}" "$@"
  rc=$?
  # 5: nothing collected in this pass (a selection that lies in the other one)
  [ "$rc" -ne 0 ] && [ "$rc" -ne 5 ] && status=$rc
  [ "$rc" -ne 5 ] && selected=1
done
[ -z "${selected:-}" ] && status=5  # no pass selected anything
exit "$status"
