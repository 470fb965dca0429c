# shellcheck shell=bash
# Runtime environment of qeelgs_ros.  Source it (bash) from any directory:
#
#     source scripts/env.sh
#
# after `make build`.  It activates .venv, sources colcon's install/setup.bash
# (qeelgs_interfaces and qeelgs_ros, as in a ROS 2 workspace), and sets:
#   PATH                    install/qeelgs_ros/lib/qeelgs_ros (qeelgs, qeelgs_node:
#                           the executables `ros2 run` starts), then .venv/bin
#                           (python, colcon, pytest)
#   AMENT_PREFIX_PATH       install/qeelgs_ros, install/qeelgs_interfaces and .venv
#                           (ament index: ros2 run/launch, get_package_share_directory)
#   CMAKE_PREFIX_PATH       the same prefixes (for building against them)
#   PYTHONPATH              build/qeelgs_ros (the symlink install: the working
#                           tree's qeelgs_ros/) and install/*/lib/python3.X/site-packages
#   LD_LIBRARY_PATH         install/qeelgs_interfaces/lib, .venv/lib and the
#                           libraries vendored by the ROS wheels (site-packages/ros_*.libs)
#   _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
#                           the wheels' .pth hook otherwise re-executes every
#                           Python process to set LD_LIBRARY_PATH; it is set here
#   ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST   DDS discovery on loopback only
#   RMW_IMPLEMENTATION=rmw_fastrtps_cpp       if unset and Fast DDS is installed
# Safe to source repeatedly and from scripts running under `set -eu`.

_qeelgs_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
_qeelgs_venv="${_qeelgs_root}/.venv"

# Prepend a directory to a colon-separated variable unless it is already there.
_qeelgs_prepend() {
    local var="$1" dir="$2" cur
    cur="${!var:-}"
    case ":${cur}:" in
        *":${dir}:"*) ;;
        *) export "${var}=${dir}${cur:+:${cur}}" ;;
    esac
}

if [ -f "${_qeelgs_venv}/bin/activate" ]; then
    # shellcheck disable=SC1091
    source "${_qeelgs_venv}/bin/activate"

    _qeelgs_site="$("${_qeelgs_venv}/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])' 2>/dev/null || true)"
    for _qeelgs_lib in "${_qeelgs_site}"/ros_*.libs; do
        if [ -d "${_qeelgs_lib}" ]; then
            _qeelgs_prepend LD_LIBRARY_PATH "${_qeelgs_lib}"
        fi
    done
    _qeelgs_prepend LD_LIBRARY_PATH "${_qeelgs_venv}/lib"
    export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1

    # The ROS wheels install their ament prefix into the venv itself.
    _qeelgs_prepend AMENT_PREFIX_PATH "${_qeelgs_venv}"
    _qeelgs_prepend CMAKE_PREFIX_PATH "${_qeelgs_venv}"

    if [ -z "${RMW_IMPLEMENTATION:-}" ] &&
        [ -e "${_qeelgs_venv}/share/ament_index/resource_index/packages/rmw_fastrtps_cpp" ]; then
        export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
    fi
else
    echo "scripts/env.sh: ${_qeelgs_venv} is missing; run 'make build' first" >&2
fi

if [ -f "${_qeelgs_root}/install/setup.bash" ]; then
    # colcon's scripts are not written for `set -u`; relax it while sourcing.
    case "$-" in *u*) _qeelgs_had_u=1 ;; *) _qeelgs_had_u=0 ;; esac
    set +u
    # shellcheck disable=SC1091
    source "${_qeelgs_root}/install/setup.bash"
    if [ "${_qeelgs_had_u}" = 1 ]; then
        set -u
    fi
    _qeelgs_prepend PATH "${_qeelgs_root}/install/qeelgs_ros/lib/qeelgs_ros"
else
    echo "scripts/env.sh: ${_qeelgs_root}/install/setup.bash is missing; run 'make build' first" >&2
fi

export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST

unset _qeelgs_root _qeelgs_venv _qeelgs_site _qeelgs_lib _qeelgs_had_u
unset -f _qeelgs_prepend
