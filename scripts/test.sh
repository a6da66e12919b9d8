#!/usr/bin/env bash
# Test command: set up the environment, then run pytest over test/.
# Extra arguments go to pytest (e.g. `-m "not lint"`, `-x`, a test path).
# pytest's exit code is returned unchanged; 5 ("no tests collected") fails too.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
# shellcheck source=scripts/env.sh
source scripts/env.sh
# No path given: pytest.ini's `testpaths = test` applies (a path argument replaces it,
# so `scripts/test.sh test/unit/test_x.py` runs just that file).
exec python -m pytest -q -p no:cacheprovider "$@"
