#!/usr/bin/env bash
# Mutation testing of flmpc_ros/core, the node-free parts of flmpc_ros/ros, msg_bridge and
# sim_node (cosmic-ray).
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
# A score per package closes the run. sim_node's tests start processes: run it in the
# environment of scripts/env.sh (the mutated copy is the one the processes import, through
# PYTHONPATH). Knobs: TEST_PYTHON (the interpreter with the package's requirements, default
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

# unit tests of the module (integration files where the module is a node: sim_node)
declare -A TESTS=(
    # flmpc_ros/core
    [flmpc_ros/core/compiled.py]="test/unit/core/test_compiled.py"
    [flmpc_ros/core/config.py]="test/unit/core/test_config.py"
    [flmpc_ros/core/controllers/autopilot.py]="test/unit/core/test_mutation_guards.py test/unit/core/test_autopilot_controller.py"
    [flmpc_ros/core/controllers/base.py]="test/unit/core/test_yaw_wrap.py test/unit/core/test_cascaded.py"
    [flmpc_ros/core/controllers/cascaded.py]="test/unit/core/test_cascaded.py"
    [flmpc_ros/core/controllers/kernels.py]="test/unit/core/test_compiled.py test/unit/core/test_controllers.py"
    [flmpc_ros/core/controllers/mpc.py]="test/unit/core/test_mutation_guards.py test/unit/core/test_controllers.py"
    [flmpc_ros/core/controllers/qp.py]="test/unit/core/test_qp_reference.py test/unit/core/test_controllers.py"
    [flmpc_ros/core/controllers/recovery.py]="test/unit/core/test_recovery.py"
    [flmpc_ros/core/delay.py]="test/unit/core/test_delay_compensation.py test/unit/core/test_mutation_guards.py"
    [flmpc_ros/core/estimator.py]="test/unit/core/test_estimator.py"
    [flmpc_ros/core/feedback.py]="test/unit/core/test_feedback.py"
    [flmpc_ros/core/model.py]="test/unit/core/test_model.py test/unit/ros/test_frames.py"
    [flmpc_ros/core/prediction.py]="test/unit/core/test_prediction.py"
    [flmpc_ros/core/rate_loop.py]="test/unit/sim/test_autopilot_vehicle.py test/unit/identify/test_identify_cli.py"
    # flmpc_ros/ros: the parts that run without a node
    [flmpc_ros/ros/watchdog.py]="test/unit/ros/test_watchdog.py"
    [flmpc_ros/ros/frames.py]="test/unit/ros/test_frames.py"
    [flmpc_ros/ros/topics.py]="test/unit/ros/test_wiring.py test/unit/msg_bridge/test_px4_wiring.py"
    [flmpc_ros/ros/wiring.py]="test/unit/ros/test_wiring.py test/unit/ros/test_node_config.py"
    [flmpc_ros/ros/params.py]="test/unit/ros/test_params_runtime.py test/unit/ros/test_node_help.py"
    [flmpc_ros/ros/processes.py]="test/unit/ros/test_processes.py"
    [flmpc_ros/ros/realtime.py]="test/unit/ros/test_realtime.py"
    [flmpc_ros/ros/controller_status.py]="test/unit/ros/test_controller_status.py"
    [flmpc_ros/ros/bag.py]="test/unit/ros/test_bag.py"
    [flmpc_ros/ros/mavros_output.py]="test/unit/ros/test_controller_mavros.py test/integration/test_controller_guards.py"
    [flmpc_ros/ros/controller_inputs.py]="test/unit/ros/test_controller_state_callbacks.py test/integration/test_controller_guards.py"
    [flmpc_ros/ros/delay_compensation.py]="test/unit/ros/test_controller_state_callbacks.py"
    # the controller node itself (a process): only its parameter handling, through the node
    [flmpc_ros/ros/controller_node.py]="test/integration/test_controller_guards.py"
    [flmpc_ros/ros/controller_diagnostics.py]="test/unit/ros/test_controller_status.py test/unit/ros/test_controller_state_callbacks.py"
    # msg_bridge
    [msg_bridge/encode.py]="test/unit/msg_bridge/test_mavlink_encode.py"
    [msg_bridge/link.py]="test/unit/msg_bridge/test_mavlink_link.py test/unit/msg_bridge/test_mavlink_encode.py"
    [msg_bridge/mavros_encode.py]="test/unit/msg_bridge/test_px4_encode.py"
    [msg_bridge/px4_encode.py]="test/unit/msg_bridge/test_pair_fresh.py test/unit/msg_bridge/test_px4_encode.py"
    [msg_bridge/px4_topics.py]="test/unit/msg_bridge/test_px4_topics.py"
    [msg_bridge/setpoints.py]="test/unit/msg_bridge/test_setpoints.py test/unit/msg_bridge/test_setpoint_cache.py test/unit/msg_bridge/test_setpoints_stream_gate.py"
    [msg_bridge/bridge.py]="test/unit/msg_bridge/test_setpoint_cache.py test/unit/msg_bridge/test_mavlink_link.py"
    # sim_node: the node's own behaviour runs as processes (integration)
    [sim_node/sim_node.py]="test/unit/sim_node/test_torque_timeout.py test/unit/sim_node/test_sim_settings.py test/integration/test_sim_seed.py"
    [sim_node/reference.py]="test/unit/ros/test_node_config.py"
)
# the default list: the five modules that held the survivors of docs/mutation.md first
MODULES=(flmpc_ros/core/controllers/mpc.py flmpc_ros/core/controllers/autopilot.py
         msg_bridge/px4_encode.py sim_node/sim_node.py flmpc_ros/ros/mavros_output.py
         flmpc_ros/ros/delay_compensation.py flmpc_ros/ros/controller_inputs.py
         flmpc_ros/core/delay.py flmpc_ros/ros/controller_node.py
         flmpc_ros/ros/watchdog.py flmpc_ros/ros/frames.py flmpc_ros/ros/topics.py
         flmpc_ros/ros/wiring.py flmpc_ros/ros/params.py flmpc_ros/ros/processes.py
         flmpc_ros/ros/realtime.py flmpc_ros/ros/controller_status.py flmpc_ros/ros/bag.py
         flmpc_ros/ros/controller_diagnostics.py
         msg_bridge/encode.py msg_bridge/link.py msg_bridge/mavros_encode.py
         msg_bridge/px4_topics.py msg_bridge/setpoints.py msg_bridge/bridge.py
         sim_node/reference.py
         flmpc_ros/core/controllers/cascaded.py flmpc_ros/core/controllers/base.py
         flmpc_ros/core/controllers/qp.py flmpc_ros/core/controllers/recovery.py
         flmpc_ros/core/controllers/kernels.py flmpc_ros/core/compiled.py
         flmpc_ros/core/config.py flmpc_ros/core/estimator.py flmpc_ros/core/rate_loop.py
         flmpc_ros/core/prediction.py flmpc_ros/core/feedback.py flmpc_ros/core/model.py)
# extra tests for a module, beside its own (the behaviours the audit found untested)
declare -A EXTRA=(
    [msg_bridge/encode.py]="test/unit/msg_bridge/test_setpoint_cache.py"
    [flmpc_ros/core/controllers/cascaded.py]="test/unit/core/test_yaw_wrap.py"
)

NO_JIT=(flmpc_ros/core/model.py flmpc_ros/core/feedback.py flmpc_ros/core/prediction.py
        flmpc_ros/core/controllers/kernels.py flmpc_ros/core/compiled.py)

# the package a module's score is added to
package_of() {
    case $1 in
        flmpc_ros/core/*) echo flmpc_ros/core ;;
        flmpc_ros/ros/*) echo flmpc_ros/ros ;;
        *) echo "${1%%/*}" ;;
    esac
}

if [ "${1:-}" = "--minutes" ]; then minutes=$2; shift 2; fi
[ $# -gt 0 ] && MODULES=("$@")

scratch=$(mktemp -d "${TMPDIR:-/tmp}/flmpc-mutation-XXXXXX")
trap 'rm -rf "$scratch"' EXIT
mkdir -p "$out"
export PYTHONDONTWRITEBYTECODE=1

total_killed=0 total_completed=0
declare -A package_killed=() package_completed=()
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
    package=$(package_of "$module")
    package_killed[$package]=$(( ${package_killed[$package]:-0} + ${killed:-0} ))
    package_completed[$package]=$(( ${package_completed[$package]:-0} + ${completed:-0} ))
done
for package in "${!package_completed[@]}"; do
    if [ "${package_completed[$package]}" -gt 0 ]; then
        echo "== $package: ${package_killed[$package]} killed of" \
            "${package_completed[$package]} completed," \
            "score $(( 100 * package_killed[$package] / package_completed[$package] )) %"
    fi
done
if [ "$total_completed" -gt 0 ]; then
    echo "== all: $total_killed killed of $total_completed completed," \
        "score $(( 100 * total_killed / total_completed )) %"
fi
