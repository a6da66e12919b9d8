#!/usr/bin/env bash
# Build the stand-in interface packages of interfaces/ (px4_msgs, mavros_msgs) into a
# venv, with PyPI colcon, the ros-jazzy-rosidl-* wheels of requirements.txt and the
# system cmake and C/C++ compilers (the recipe of ROS_ON_PIP.md, "Custom interface
# packages").  scripts/env.sh runs it after installing requirements.txt:
#
#     bash scripts/build_interfaces.sh REPO_ROOT VENV
#
# A colcon user on the pip-wheel ROS builds them (or the real px4_msgs/mavros_msgs) in a
# workspace after one step that this script also does first, pointing the message wheels'
# CMake exports at this interpreter's include directories:
#
#     bash scripts/build_interfaces.sh --fix-exports "$VIRTUAL_ENV"
#     AMENT_PREFIX_PATH="$VIRTUAL_ENV" colcon build --paths interfaces/px4_msgs \
#         interfaces/mavros_msgs --cmake-args -DPython3_EXECUTABLE="$VIRTUAL_ENV/bin/python" \
#         -DBUILD_TESTING=OFF
#
# It installs into VENV itself (CMAKE_INSTALL_PREFIX=VENV, an ament prefix), so no
# setup file needs sourcing.  It is a no-op when the hash of interfaces/,
# requirements.txt and this script equals VENV/.interfaces.sha256 and both packages
# import.  A px4_msgs that is not ours (a real one, e.g. from /opt/ros) is never
# replaced or shadowed: the build is skipped for a package that the venv's python
# already imports from outside VENV.
set -euo pipefail

# The message wheels' CMake exports name the wheel builder's Python and numpy include
# paths (/opt/python/cp3XX-cp3XX/...), which CMake refuses as missing; point them at this
# interpreter's.  Idempotent; needed again after any reinstall of a message wheel.
fix_exports() {
    local venv=$1 python=$1/bin/python py_include np_include exports
    py_include=$("$python" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
    np_include=$("$python" -c 'import numpy; print(numpy.get_include())')
    exports=$(grep -l "/opt/python/" "$venv"/share/*/cmake/*Export.cmake 2>/dev/null || true)
    if [ -n "$exports" ]; then
        # shellcheck disable=SC2086
        sed -i -E \
            -e "s#/opt/python/cp3[0-9]+-cp3[0-9]+/lib/python3\.[0-9]+/site-packages/numpy/_core/include#${np_include}#g" \
            -e "s#/opt/python/cp3[0-9]+-cp3[0-9]+/include/python3\.[0-9]+#${py_include}#g" \
            $exports
    fi
}

if [ "${1:-}" = "--fix-exports" ]; then
    if [ -z "${2:-}" ] || [ ! -x "$2/bin/python" ]; then
        echo "build_interfaces.sh: usage: build_interfaces.sh --fix-exports VENV" >&2
        exit 1
    fi
    fix_exports "$(cd "$2" && pwd)"
    exit 0
fi

root=${1:-}
venv=${2:-}
if [ -z "$root" ] || [ -z "$venv" ] || [ ! -x "$venv/bin/python" ]; then
    echo "build_interfaces.sh: usage: build_interfaces.sh REPO_ROOT VENV (an existing venv)" >&2
    exit 1
fi
root=$(cd "$root" && pwd)
venv=$(cd "$venv" && pwd)
python="$venv/bin/python"
packages=(px4_msgs mavros_msgs)

want=$(cd "$root" && {
    find interfaces -type f -print0 | sort -z | xargs -0 sha256sum
    sha256sum requirements.txt scripts/build_interfaces.sh
} | sha256sum | cut -d" " -f1)
have=$(cat "$venv/.interfaces.sha256" 2>/dev/null || true)

# Where each package imports from now: 'ours' (inside the venv), 'foreign', or 'none'.
origin() {
    "$python" - "$1" "$venv" <<'PY'
import importlib.util
import os
import sys

name, venv = sys.argv[1], os.path.realpath(sys.argv[2])
try:
    spec = importlib.util.find_spec(f'{name}.msg')
except ImportError:
    spec = None
if spec is None or not spec.origin:
    print('none')
else:
    print('ours' if os.path.realpath(spec.origin).startswith(venv + os.sep) else 'foreign')
PY
}

to_build=()
for package in "${packages[@]}"; do
    case "$(origin "$package")" in
        foreign) echo "build_interfaces.sh: $package is already installed elsewhere; using it" >&2 ;;
        ours) [ "$want" = "$have" ] || to_build+=("$package") ;;
        *) to_build+=("$package") ;;
    esac
done
if [ ${#to_build[@]} -eq 0 ]; then
    exit 0
fi

for tool in cmake cc c++; do
    command -v "$tool" >/dev/null 2>&1 || {
        echo "build_interfaces.sh: $tool not found (apt-get install cmake g++)" >&2
        exit 1
    }
done

fix_exports "$venv"

work=$(mktemp -d "${TMPDIR:-/tmp}/flmpc-interfaces.XXXXXX")
trap 'rm -rf "$work"' EXIT
log="$work/build.log"
jobs=$(nproc 2>/dev/null || echo 2)

# What colcon's ament_cmake task runs, minus colcon: configure, build and install each
# package straight into the venv (colcon would force its own install base).  rosidl
# finds its generators and typesupports through the ament index of the venv.
echo "build_interfaces.sh: building ${to_build[*]} into $venv" >&2
for package in "${to_build[@]}"; do
    if ! (PATH="$venv/bin:$PATH" AMENT_PREFIX_PATH="$venv" CMAKE_PREFIX_PATH="$venv" \
            bash -c 'cmake -S "$1" -B "$2" -DCMAKE_INSTALL_PREFIX="$3" \
                         -DPython3_EXECUTABLE="$4" -DBUILD_TESTING=OFF -DFLMPC_PYTHON_ONLY=ON \
                         -DCMAKE_BUILD_TYPE=Release \
                     && cmake --build "$2" -j "$5" && cmake --install "$2"' \
            build "$root/interfaces/$package" "$work/$package" "$venv" "$python" "$jobs") \
            >"$log" 2>&1; then
        echo "build_interfaces.sh: building $package failed; the last lines of its log:" >&2
        tail -n 60 "$log" >&2
        exit 1
    fi
done

# The messages import from the venv's site-packages; their libraries sit in VENV/lib.
for package in "${to_build[@]}"; do
    if ! LD_LIBRARY_PATH="$venv/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" \
            "$python" -c "import $package.msg" 2>"$work/import.err"; then
        echo "build_interfaces.sh: $package was built but does not import:" >&2
        cat "$work/import.err" >&2
        exit 1
    fi
done
printf "%s\n" "$want" >"$venv/.interfaces.sha256"
