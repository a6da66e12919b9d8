#!/usr/bin/env bash
# Main job: reproduce the paper's case-2 comparison and print its table.
# Extra arguments go to flmpc_ros.reproduce; OUT sets the output folder.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
# shellcheck source=scripts/env.sh
source scripts/env.sh
exec python -m flmpc_ros.reproduce --case 2 --out "${OUT:-out/main}" "$@"
