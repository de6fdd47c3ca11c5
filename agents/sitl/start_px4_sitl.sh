#!/usr/bin/env bash
# Start N PX4 SITL instances (SIH or gazebo per $PX4_SIM_MODEL, default "sihsim_quadx") with
# `px4 -i n`: instance n has MAV_SYS_ID n+1 and sends its onboard-API MAVLink stream to UDP
# 14540+n (connect the adapter with udpin:127.0.0.1:$((14540+n))).
#   PX4_SITL=/path/to/build/px4_sitl_default/bin/px4 ./start_px4_sitl.sh 4 [WORKDIR]
# UNVERIFIED here (no PX4 build on this machine): the rootfs/etc layout follows
# Tools/simulation/sitl_multiple_run.sh of PX4 v1.14+; adjust PX4_ETC if your tree differs.
set -euo pipefail
N="${1:-4}"
WORK="${2:-${TMPDIR:-/tmp}/swarmform-px4}"
BIN="${PX4_SITL:?set PX4_SITL to the px4 binary}"
BUILD="$(cd "$(dirname "$BIN")/.." && pwd)"
PX4_ETC="${PX4_ETC:-$BUILD/etc}"
LAT0="${HOME_LAT:-47.397742}"; LON0="${HOME_LON:-8.545594}"; ALT0="${HOME_ALT:-488}"
SPACING_M="${SPACING_M:-10}"
export PX4_SIM_MODEL="${PX4_SIM_MODEL:-sihsim_quadx}"
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait || true; }
trap cleanup EXIT INT TERM
for ((n = 0; n < N; n++)); do
  dir="$WORK/px4_$n"; mkdir -p "$dir"
  lon=$(python3 -c "import math;print(f'{$LON0 + math.degrees($n*$SPACING_M/(6378100*math.cos(math.radians($LAT0)))):.7f}')")
  (cd "$dir" && export PX4_HOME_LAT="$LAT0" PX4_HOME_LON="$lon" PX4_HOME_ALT="$ALT0" && exec "$BIN" -i "$n" -d -s etc/init.d-posix/rcS -w "$dir" "$PX4_ETC" >"$dir/px4.log" 2>&1) &
  pids+=($!)
  echo "px4_$n: udpin:127.0.0.1:$((14540 + n)) sysid $((n + 1)) home $LAT0,$lon dir $dir"
done
wait
