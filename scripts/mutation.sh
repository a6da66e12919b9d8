#!/usr/bin/env bash
# Mutation testing of the core, frames, encoder and watchdog modules (cosmic-ray).
#
#     pip install -r requirements-dev.txt      # once; a dev extra, not used by CI
#     bash scripts/mutation.sh [--minutes N] [MODULE ...]
#
# For each module (default: all of MODULES below) cosmic-ray changes one operator at a
# time (+ to -, < to <=, a constant, a dropped branch...) and runs the unit tests that
# cover that module; a mutant the tests do not fail on "survives". cosmic-ray rewrites
# the file it mutates, so everything runs in a copy of the work tree in a temporary
# directory: the tree itself is never touched. --minutes bounds each module's run (the
# mutants not reached are reported as pending). Prints, per module, the mutants killed,
# survived, timed out and pending, the score (killed / completed), and the diff of every
# survivor; the sessions (sqlite) are kept in $MUTATION_OUT (default out/mutation).
# Knobs: TEST_PYTHON (the interpreter with the package's requirements, default
# .venv/bin/python), COSMIC_RAY_BIN (the directory of cosmic-ray, default: on PATH).
# A module with numba kernels is mutated with the kernels run as plain Python
# (FLMPC_NO_JIT=1): the same results, without a compile of every mutant. Operators that
# only turn float arithmetic into a TypeError (bitwise, shifts, "is") are filtered out.
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
test_python=${TEST_PYTHON:-$repo/.venv/bin/python}
bin=${COSMIC_RAY_BIN:+$COSMIC_RAY_BIN/}
out=$(realpath -m "${MUTATION_OUT:-$repo/out/mutation}")
minutes=0

declare -A TESTS=(
    [flmpc_ros/ros/watchdog.py]="test/unit/ros/test_watchdog.py"
    [flmpc_ros/ros/frames.py]="test/unit/ros/test_frames.py"
    [msg_bridge/encode.py]="test/unit/msg_bridge/test_mavlink_encode.py"
    [flmpc_ros/core/controllers/cascaded.py]="test/unit/core/test_cascaded.py"
    [flmpc_ros/core/controllers/base.py]="test/unit/core/test_yaw_wrap.py"
    [flmpc_ros/core/prediction.py]="test/unit/core/test_prediction.py"
    [flmpc_ros/core/delay.py]="test/unit/core/test_delay_compensation.py"
    [flmpc_ros/core/feedback.py]="test/unit/core/test_feedback.py"
    [flmpc_ros/core/model.py]="test/unit/core/test_model.py test/unit/ros/test_frames.py"
)
MODULES=(flmpc_ros/ros/watchdog.py flmpc_ros/ros/frames.py msg_bridge/encode.py
         flmpc_ros/core/controllers/cascaded.py flmpc_ros/core/controllers/base.py
         flmpc_ros/core/prediction.py flmpc_ros/core/delay.py flmpc_ros/core/feedback.py
         flmpc_ros/core/model.py)
# extra tests for a module, beside its own (the behaviours the audit found untested)
declare -A EXTRA=(
    [msg_bridge/encode.py]="test/unit/msg_bridge/test_setpoint_cache.py"
    [flmpc_ros/core/controllers/cascaded.py]="test/unit/core/test_yaw_wrap.py"
)

NO_JIT=(flmpc_ros/core/model.py flmpc_ros/core/feedback.py flmpc_ros/core/prediction.py)

if [ "${1:-}" = "--minutes" ]; then minutes=$2; shift 2; fi
[ $# -gt 0 ] && MODULES=("$@")

scratch=$(mktemp -d "${TMPDIR:-/tmp}/flmpc-mutation-XXXXXX")
trap 'rm -rf "$scratch"' EXIT
mkdir -p "$out"
export PYTHONDONTWRITEBYTECODE=1

total_killed=0 total_completed=0
for module in "${MODULES[@]}"; do
    tests=${TESTS[$module]:?"no tests listed for $module"}
    tests="$tests ${EXTRA[$module]:-}"
    name=$(echo "$module" | tr '/.' '__')
    # a fresh copy per module: a run cut short by --minutes may leave its mutant in place
    work=$scratch/$name
    mkdir -p "$work"
    (cd "$repo" && tar --exclude=./.venv --exclude=./.git --exclude=./build --exclude=./out \
        --exclude=__pycache__ -cf - .) | (cd "$work" && tar xf -)
    cd "$work"
    export PYTHONPATH=$work
    config=$work/$name.toml session=$out/$name.sqlite
    cat >"$config" <<TOML
[cosmic-ray]
module-path = "$module"
timeout = 300.0
excluded-modules = []
test-command = "$test_python -m pytest -x -q -p no:cacheprovider $tests"

[cosmic-ray.distributor]
name = "local"
TOML
    cat >>"$config" <<'TOML'

[cosmic-ray.filters.operators-filter]
exclude-operators = [
    "core/ReplaceBinaryOperator_.*_(BitAnd|BitOr|BitXor|LShift|RShift|FloorDiv|Mod|Pow)",
    "core/ReplaceBinaryOperator_(BitAnd|BitOr|BitXor|LShift|RShift|FloorDiv|Mod|Pow)_.*",
    "core/ReplaceComparisonOperator_.*_(Is|IsNot)",
    "core/ReplaceComparisonOperator_(Is|IsNot)_.*",
]
TOML
    rm -f "$session"
    "${bin}cosmic-ray" init "$config" "$session"
    "${bin}cr-filter-operators" "$session" "$config"
    echo "== $module, tests: $tests"
    if [[ " ${NO_JIT[*]} " == *" $module "* ]]; then export FLMPC_NO_JIT=1; else unset FLMPC_NO_JIT; fi
    if [ "$minutes" != 0 ]; then
        timeout --signal=INT "$(( minutes * 60 ))" "${bin}cosmic-ray" exec "$config" \
            "$session" || true
    else
        "${bin}cosmic-ray" exec "$config" "$session"
    fi
    "$test_python" "$repo/scripts/mutation_report.py" "$session" "$module" \
        | tee "$out/$name.txt"
    read -r killed completed < <(tail -1 "$out/$name.txt" | sed -n 's/^counts //p') || true
    total_killed=$((total_killed + ${killed:-0}))
    total_completed=$((total_completed + ${completed:-0}))
done
if [ "$total_completed" -gt 0 ]; then
    echo "== all: $total_killed killed of $total_completed completed," \
        "score $(( 100 * total_killed / total_completed )) %"
fi
