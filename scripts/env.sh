#!/usr/bin/env bash
# Run a command inside the workspace environment: the venv, and the colcon overlay in ./install
# (as `source install/setup.bash` does on a ROS 2 machine). Example: scripts/env.sh python -m pytest
set -eo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [[ ! -f "$repo/install/setup.sh" ]]; then
  echo "env.sh: $repo/install/setup.sh is missing; run scripts/setup.sh first" >&2
  exit 2
fi
# shellcheck disable=SC1091
source "$repo/.venv/bin/activate"
# The ROS wheels in the venv play the part of /opt/ros/jazzy: the underlay of the ament index.
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
# The colcon-generated setup.sh locates itself through this variable when sourced from bash.
COLCON_CURRENT_PREFIX="$repo/install" source "$repo/install/setup.sh"
exec "$@"
