#!/usr/bin/env bash
# Runs the whole test suite (bootstraps .venv first). Extra arguments go to pytest.
# Two passes: the tests that run in this process alone on pytest-xdist workers, one per
# core (QUAD_STABILITY_TEST_JOBS to change it), then those marked `serial` (they start
# processes or measure wall time: test/conftest.py) one at a time. It fails if either fails.
source "$(dirname "${BASH_SOURCE[0]}")/bootstrap.sh"
cd "$ROOT"
set +e  # bootstrap.sh's -e: both passes run whatever the first gives
jobs=${QUAD_STABILITY_TEST_JOBS:-$(nproc)}
status=0
for pass in parallel serial; do
  if [ "$pass" = parallel ]; then
    args=(-m "not serial"); [ "$jobs" -gt 1 ] && args+=(-n "$jobs")
  else
    args=(-m serial)
  fi
  echo "== scripts/test.sh: the $pass tests"
  "$PY" -m pytest -p no:cacheprovider "${args[@]}" "$@"
  rc=$?
  # 5: nothing collected in this pass (a selection that lies in the other one)
  [ "$rc" -ne 0 ] && [ "$rc" -ne 5 ] && status=$rc
  [ "$pass" = parallel ] && first_rc=$rc
done
[ "$first_rc" -eq 5 ] && [ "$rc" -eq 5 ] && status=5
exit "$status"
