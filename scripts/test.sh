#!/usr/bin/env bash
# Test command: set up the environment, then run pytest over test/.
# Extra arguments go to pytest (e.g. `-m "not lint"`, `-x`, a test path).
# pytest's exit code is returned unchanged; 5 ("no tests collected") fails too.
#
# The suite runs on one pytest-xdist worker per core (FLMPC_TEST_WORKERS overrides it;
# 1 runs it in this process), each whole file on one worker, so that a module's shared
# node start-ups stay shared. Each worker runs in its own network and mount namespaces
# (scripts/isolated_python): the tests' ROS domains, ports and shared memory cannot meet
# across workers. Where namespaces cannot be made, the suite runs serially.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
# shellcheck source=scripts/env.sh
source scripts/env.sh
workers="${FLMPC_TEST_WORKERS:-$(nproc)}"
isolated="$PWD/scripts/isolated_python"
export FLMPC_WORKER_PYTHON="$VIRTUAL_ENV/bin/python"
if (( workers > 1 )) && "$isolated" -c '' 2>/dev/null; then
    # No path given: pytest.ini's `testpaths = test` applies (a path argument replaces it,
    # so `scripts/test.sh test/unit/test_x.py` runs just that file).
    exec python -m pytest -q -p no:cacheprovider -n "$workers" --dist loadfile \
        --tx "${workers}*popen//python=$isolated" "$@"
fi
(( workers > 1 )) && echo "test.sh: no namespaces for isolated workers here: one worker" >&2
exec python -m pytest -q -p no:cacheprovider "$@"
