#!/usr/bin/env bash
# Start N PX4 SITL instances (SIH quadrotor, no simulator GUI; $PX4_SIM_MODEL, default
# "sihsim_quadx") for configs/swarm4-px4-sitl.toml: instance n (`px4 -i n`) has MAVLink system
# id n+1, sends its onboard-API link to UDP 14540+n (agent URL udpin:127.0.0.1:<14540+n>), home
# n·10 m east of PX4's default home, its own working directory. Stays in the foreground;
# Ctrl-C stops all instances. Ready about 3 s after start.
#   agents/sitl/start_px4_sitl.sh 4 [WORKDIR]
# The binary: $PX4_SITL, else ../shared/sitl/px4/bin/px4 beside the project; its ROMFS is the
# etc/ beside bin/ ($PX4_ETC overrides). PX4 sends instances above 9 to the shared UDP 14549,
# so N is at most 10.
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
N="${1:-4}"
WORK="${2:-${TMPDIR:-/tmp}/swarmform-px4}"
BIN="${PX4_SITL:-$ROOT/../shared/sitl/px4/bin/px4}"
[[ -x "$BIN" ]] || { echo "no px4 at $BIN: set PX4_SITL" >&2; exit 2; }
BIN="$(cd "$(dirname "$BIN")" && pwd)/$(basename "$BIN")"
PX4_ETC="${PX4_ETC:-$(cd "$(dirname "$BIN")/.." && pwd)/etc}"
LAT0="${HOME_LAT:-47.397742}"; LON0="${HOME_LON:-8.545594}"; ALT0="${HOME_ALT:-488}"
SPACING_M="${SPACING_M:-10}"
(( N >= 1 && N <= 10 )) || { echo "N must be 1..10" >&2; exit 2; }
export PX4_SIM_MODEL="${PX4_SIM_MODEL:-sihsim_quadx}"
# PX4's own SITL parameter override (rcS applies PX4_PARAM_<name>): the SIH quadrotor's linear
# drag (SIH_KDV 1 N/(m/s) on 1 kg) is cancelled only by the velocity integrator, which the stock
# MPC_XY_VEL_I_ACC 0.4 builds over many seconds; 1.0 halves the tracking lag at 1 m/s
# (agents/sitl/README.md). Export another value to override it.
export PX4_PARAM_MPC_XY_VEL_I_ACC="${PX4_PARAM_MPC_XY_VEL_I_ACC:-1.0}"
mkdir -p "$WORK"
# rcS calls the px4-<module> entries of bin/, which must be links to px4. If a copy turned them
# into plain files, use a private directory of links to the same binary.
if [[ ! -x "$(dirname "$BIN")/px4-param" ]]; then
  links="$WORK/px4-bin"; mkdir -p "$links"
  ln -sf "$BIN" "$links/px4"
  for entry in "$(dirname "$BIN")"/px4-*; do
    name="$(basename "$entry")"
    if [[ "$name" == *.sh ]]; then cp -f "$entry" "$links/$name"; else ln -sf px4 "$links/$name"; fi
  done
  BIN="$links/px4"
fi
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait || true; }
trap cleanup EXIT INT TERM
for ((n = 0; n < N; n++)); do
  dir="$WORK/px4_$n"; mkdir -p "$dir"
  lon=$(awk -v lon="$LON0" -v lat="$LAT0" -v d="$((n * SPACING_M))" \
    'BEGIN { printf "%.7f", lon + d / (6378100 * cos(lat * 3.14159265358979 / 180)) * 180 / 3.14159265358979 }')
  (cd "$dir" && export PX4_HOME_LAT="$LAT0" PX4_HOME_LON="$lon" PX4_HOME_ALT="$ALT0" \
    && exec "$BIN" -i "$n" -d -s etc/init.d-posix/rcS -w "$dir" "$PX4_ETC" >"$dir/px4.log" 2>&1) &
  pids+=($!)
  echo "px4_$n: udpin:127.0.0.1:$((14540 + n)) sysid $((n + 1)) home $LAT0,$lon dir $dir"
done
echo "ready in about 3 s; Ctrl-C stops them"
wait
