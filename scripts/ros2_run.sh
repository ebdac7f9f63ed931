#!/usr/bin/env bash
# `ros2 run PACKAGE EXECUTABLE [ARGS...]` for machines without the ros2 CLI (the PyPI wheels).
# Same lookup as ros2run: the package prefix from the ament index on AMENT_PREFIX_PATH, then the
# executable at <prefix>/lib/<package>/<executable>.
set -eo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [[ $# -lt 2 ]]; then
  echo "usage: ros2_run.sh PACKAGE EXECUTABLE [ARGS...]" >&2
  exit 2
fi
pkg="$1"; exe="$2"; shift 2
exec "$repo/scripts/env.sh" bash -c '
  prefix="$(python -c "import sys; from ament_index_python.packages import get_package_prefix as g; print(g(sys.argv[1]))" "$0")" || exit 2
  path="$prefix/lib/$0/$1"
  if [[ ! -x "$path" ]]; then echo "ros2_run.sh: no executable $1 in package $0" >&2; exit 2; fi
  shift
  exec "$path" "$@"' "$pkg" "$exe" "$@"
