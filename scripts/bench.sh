#!/usr/bin/env bash
# flmpc-bench with its peers: set up the environment, add the bench-only
# dependencies (requirements-bench.txt), then run the benchmark.
# Arguments go to flmpc-bench (e.g. --quick, --no-peers, --out DIR).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
# shellcheck source=scripts/env.sh
source scripts/env.sh
stamp="$VIRTUAL_ENV/.requirements-bench.sha256"
want=$(sha256sum requirements-bench.txt | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null || true)" != "$want" ]; then
    echo 'bench.sh: installing requirements-bench.txt' >&2
    python -m pip install -q -r requirements-bench.txt 2>&1 \
        | grep -v 'is ignored: it is neither a file nor a directory' >&2 || true
    python -c 'import do_mpc, casadi' 2>/dev/null
    printf '%s\n' "$want" >"$stamp"
fi
exec python -m flmpc_ros.bench "$@"
