# shellcheck shell=bash
# Project environment for flmpc_ros.  Source it, do not execute it:
#
#     source scripts/env.sh
#
# It makes sure .venv (Python 3.11, falling back to python3) holds exactly
# requirements.txt, re-installs this package into it NON-editably (so
# $VIRTUAL_ENV/share/flmpc_ros and the executables in $VIRTUAL_ENV/lib/flmpc_ros
# have the layout `ros2 run` / ament_index_python expect), and exports the
# environment the project's scripts and tests run in.  Installing is quiet;
# any failure prints pip's log and makes `source` return non-zero (it never
# exits your shell).
#
# Knobs: FLMPC_VENV (default <repo>/.venv), FLMPC_PYTHON (interpreter used to
# create the venv), ROS_DOMAIN_ID (default 77).

# The installer runs as its own `bash -euo pipefail` process: strict mode then
# holds even when this file is sourced from `if`, `||` or `&&` (where bash
# silently ignores `set -e`), and the caller's shell options are untouched.
_FLMPC_ENV_INSTALL='
root=$1
venv=$2
# `python -m venv --clear DIR` empties DIR: never point it at anything but a venv.
if [ -z "$root" ] || [ -z "$venv" ]; then
    echo "env.sh: the installer needs the repository root and the venv path" >&2
    exit 1
fi
case "$(cd "$root" && pwd)" in
    "$(mkdir -p "$venv" && cd "$venv" && pwd)")
        echo "env.sh: refusing to use the repository root $root as the venv" >&2
        exit 1 ;;
esac
if [ -n "$(ls -A "$venv" 2>/dev/null)" ] && [ ! -f "$venv/pyvenv.cfg" ]; then
    echo "env.sh: $venv is not empty and not a venv (no pyvenv.cfg); refusing to clear it" >&2
    exit 1
fi
cd "$root"
mkdir -p "$(dirname "$venv")"
log=$(mktemp)
trap "rm -f \"\$log\"" EXIT

run_quiet() {
    if ! "$@" >"$log" 2>&1; then
        echo "env.sh: command failed: $*" >&2
        # The machine pip config adds a find-links that pip warns about hundreds
        # of times; drop those lines so the real error shows.
        grep -v "is ignored: it is neither a file nor a directory" "$log" \
            | tail -n 60 >&2 || true
        exit 1
    fi
}

# Serialise concurrent callers (parallel runs share one venv and build/).
if command -v flock >/dev/null 2>&1; then
    lock="${TMPDIR:-/tmp}/flmpc-env-$(printf "%s" "$venv" | sha256sum | cut -c1-16).lock"
    exec 9>"$lock"
    flock 9
fi

# uv (pinned here) installs requirements.txt when it can: the same wheels pip resolves,
# several times faster (timed in docs/history.md, on the duration of the test suite). It
# byte-compiles them as pip does: where PYTHONDONTWRITEBYTECODE is set (as on this
# machine), every node process would otherwise compile the modules it imports at each
# start. Where uv does not install, pip does the same job.
uv_requirement="uv==0.13.8"
want=$({ cat requirements.txt; echo "$uv_requirement"; } | sha256sum | cut -d" " -f1)
have=$(cat "$venv/.requirements.sha256" 2>/dev/null || true)
if [ ! -x "$venv/bin/python" ] || [ "$want" != "$have" ]; then
    if [ ! -x "$venv/bin/python" ]; then
        py=${FLMPC_PYTHON:-}
        if [ -z "$py" ]; then
            py=$(command -v python3.11 || command -v python3) || {
                echo "env.sh: neither python3.11 nor python3 found" >&2
                exit 1
            }
        fi
        echo "env.sh: creating $venv with $("$py" --version 2>&1)" >&2
        run_quiet "$py" -m venv --clear "$venv"
    fi
    echo "env.sh: installing requirements.txt into $venv" >&2
    if ! { "$venv/bin/python" -m pip install -q "$uv_requirement" \
           && "$venv/bin/uv" pip install -q --compile-bytecode --python "$venv/bin/python" \
                  -r requirements.txt; } >"$log" 2>&1; then
        echo "env.sh: uv did not install the requirements ($(tail -n 1 "$log")); using pip" >&2
        run_quiet "$venv/bin/python" -m pip install -q -r requirements.txt
    fi
    printf "%s\n" "$want" >"$venv/.requirements.sha256"
fi

# The stand-in interface packages of interfaces/ (px4_msgs, mavros_msgs), built into the
# venv; a no-op unless interfaces/, requirements.txt or the build script changed.
run_quiet bash scripts/build_interfaces.sh "$root" "$venv"

# Re-install the package itself every time (no deps: fast).  Non-editable,
# because editable installs skip data_files (no ament index marker, no
# share/flmpc_ros).  setuptools reuses build/lib between builds, so clear it
# first, or files deleted from the tree would still be installed.
rm -rf build/lib build/bdist.*
run_quiet "$venv/bin/python" -m pip install -q --no-deps --no-build-isolation \
    --force-reinstall .
# pip installs from a wheel, and wheels put console scripts in bin/ whatever
# setup.cfg says (only `setup.py install`, as colcon runs it, honours
# install_scripts).  Lay them out in lib/flmpc_ros/ too, where `ros2 run` and
# launch_ros look for executables; the bin/ copies stay for shell use.
rm -rf "$venv/lib/flmpc_ros"
mkdir -p "$venv/lib/flmpc_ros"
"$venv/bin/python" - "$venv" <<"PY"
import shutil
import sys
from importlib.metadata import distribution

venv = sys.argv[1]
for ep in distribution("flmpc_ros").entry_points:
    if ep.group == "console_scripts":
        shutil.copy2(f"{venv}/bin/{ep.name}", f"{venv}/lib/flmpc_ros/{ep.name}")
PY
if [ ! -f "$venv/share/flmpc_ros/package.xml" ]; then
    echo "env.sh: $venv/share/flmpc_ros/package.xml missing after install" >&2
    exit 1
fi
'

_flmpc_env_setup() {
    local root venv
    root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)" || return 1
    venv="${FLMPC_VENV:-$root/.venv}"

    bash -euo pipefail -c "$_FLMPC_ENV_INSTALL" env.sh "$root" "$venv" || return 1

    export VIRTUAL_ENV="$venv"
    case ":$PATH:" in
        *":$venv/bin:"*) ;;
        *) export PATH="$venv/bin:$PATH" ;;
    esac
    unset PYTHONHOME
    export AMENT_PREFIX_PATH="$venv"
    export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
    export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-77}"
    export PYTHONUNBUFFERED=1
    export MPLBACKEND=Agg
}

if _flmpc_env_setup; then
    unset -f _flmpc_env_setup
    unset _FLMPC_ENV_INSTALL
else
    unset -f _flmpc_env_setup
    unset _FLMPC_ENV_INSTALL
    echo 'env.sh: environment setup failed' >&2
    # `return` when sourced (the normal case); `exit` if someone executed it.
    return 1 2>/dev/null || exit 1
fi
