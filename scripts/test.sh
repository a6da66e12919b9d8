#!/usr/bin/env bash
# Test command: set up the environment, then run pytest over test/.
# Extra arguments go to pytest (e.g. `-m "not lint"`, `-x`, a test path).
# pytest's exit code is returned unchanged; 5 ("no tests collected") fails too.
#
# The suite runs on one pytest-xdist worker per core (FLMPC_TEST_WORKERS overrides it;
# 1 runs it in this process), each whole file on one worker, so that a module's shared
# node start-ups stay shared. Each worker runs in its own network and mount namespaces
# (scripts/isolated_python): the tests' ROS domains, ports and shared memory cannot meet
# across workers. Where namespaces cannot be made, the suite runs serially. With no
# arguments, the tests marked `serial` (real-time behaviour judged against wall-clock
# bounds, which the other worker's load can distort) run alone after the parallel phase.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
# shellcheck source=scripts/env.sh
source scripts/env.sh
workers="${FLMPC_TEST_WORKERS:-$(nproc)}"
isolated="$PWD/scripts/isolated_python"
export FLMPC_WORKER_PYTHON="$VIRTUAL_ENV/bin/python"
pytest=(python -m pytest -q -p no:cacheprovider)
if (( workers > 1 )) && "$isolated" -c '' 2>/dev/null; then
    parallel=(-n "$workers" --dist loadfile --tx "${workers}*popen//python=$isolated")
    if (( $# > 0 )); then
        exec "${pytest[@]}" "${parallel[@]}" "$@"
    fi
    # No path given: pytest.ini's `testpaths = test` applies.
    status=0
    "${pytest[@]}" "${parallel[@]}" -m "not serial" || status=$?
    "${pytest[@]}" -m serial || { rc=$?; (( status == 0 )) && status=$rc; }
    exit "$status"
fi
(( workers > 1 )) && echo "test.sh: no namespaces for isolated workers here: one worker" >&2
exec "${pytest[@]}" "$@"
