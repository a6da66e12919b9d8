#!/usr/bin/env bash
# Main job: the paper's case 2 as a closed loop over DDS. sim_node, controller and
# reference run as separate ROS 2 processes (lockstep on sim_node's /clock, so the run
# is deterministic); the metrics table is printed and metrics.json + a PNG written.
# Extra arguments go to flmpc-closed-loop (--scenario, --controller, --realtime, ...);
# OUT sets the output folder. DDS stays on this machine (LOCALHOST, ROS_DOMAIN_ID 77).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
# shellcheck source=scripts/env.sh
source scripts/env.sh
exec python -m flmpc_ros.ros.closed_loop --out "${OUT:-out/main}" "$@"
