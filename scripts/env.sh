# Sourced by every pip-rover script (and usable by hand: `source scripts/env.sh`).
# Puts the built workspace on the path and applies the network rule: DDS
# discovery stays on this host, and each run gets its own ROS domain.
#
# The network rule is not optional: LOCALHOST is forced, not defaulted.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
unset ROS_STATIC_PEERS
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
  # 1..100: a per-run domain so that concurrent runs never cross-talk.
  export ROS_DOMAIN_ID=$(( ($$ % 100) + 1 ))
fi
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
export MPLBACKEND=Agg
export PYTHONDONTWRITEBYTECODE=1

PIP_ROVER_ROOT="$(cd -P "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export PIP_ROVER_ROOT
if [ -z "${ROS_DISTRO:-}" ] && [ -x "$PIP_ROVER_ROOT/.venv/bin/python" ]; then
  # PyPI path (b): the venv holds rclpy, the messages, Fast DDS and colcon.
  export VIRTUAL_ENV="$PIP_ROVER_ROOT/.venv"
  export PATH="$VIRTUAL_ENV/bin:$PATH"
  # The wheels install their ament index in the venv prefix.
  case ":${AMENT_PREFIX_PATH:-}:" in *":$VIRTUAL_ENV:"*) ;;
    *) export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}";; esac
fi
if [ -f "$PIP_ROVER_ROOT/install/setup.bash" ]; then
  # colcon's setup scripts read unset variables; relax nounset while sourcing.
  case $- in *u*) _pr_nounset=1; set +u;; *) _pr_nounset=0;; esac
  # shellcheck disable=SC1091
  source "$PIP_ROVER_ROOT/install/setup.bash"
  [ "$_pr_nounset" = 1 ] && set -u
  unset _pr_nounset
  # ament_python puts executables in lib/<pkg>/, where `ros2 run` finds them; path (b)
  # has no ros2 command, so they go on PATH too (pip_design, mission, track_design, ...).
  for _pr_lib in "$PIP_ROVER_ROOT"/install/pip_rover_*/lib/pip_rover_*; do
    case ":$PATH:" in *":$_pr_lib:"*) ;; *) [ -d "$_pr_lib" ] && PATH="$_pr_lib:$PATH";; esac
  done
  unset _pr_lib
  export PATH
fi
