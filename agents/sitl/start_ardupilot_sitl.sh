#!/usr/bin/env bash
# Start N ArduCopter SITL instances: instance n listens on TCP 5760+10n, sysid n+1, its own
# working directory, homes 10 m apart along east. Stays in the foreground (SITL exits with its
# parent): Ctrl-C stops them all.
#   ARDUPILOT_SITL=/path/to/arducopter ./start_ardupilot_sitl.sh 4 [SPEEDUP] [WORKDIR]
# Needs copter.parm next to the binary or in $ARDUPILOT_DEFAULTS (Tools/autotest/default_params/copter.parm).
set -euo pipefail
N="${1:-4}"
SPEEDUP="${2:-1}"
WORK="${3:-${TMPDIR:-/tmp}/swarmform-sitl}"
BIN="${ARDUPILOT_SITL:?set ARDUPILOT_SITL to the arducopter binary}"
DEFAULTS="${ARDUPILOT_DEFAULTS:-$(dirname "$BIN")/copter.parm}"
LAT0="${HOME_LAT:--35.363261}"; LON0="${HOME_LON:-149.165230}"; ALT0="${HOME_ALT:-584}"
SPACING_M="${SPACING_M:-10}"
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait || true; }
trap cleanup EXIT INT TERM
for ((n = 0; n < N; n++)); do
  dir="$WORK/copter$n"; mkdir -p "$dir"
  # east offset n*SPACING_M metres: dlon = d / (R cos lat) in degrees (R = 6378100 m)
  lon=$(python3 -c "import math;print(f'{$LON0 + math.degrees($n*$SPACING_M/(6378100*math.cos(math.radians($LAT0)))):.7f}')")
  defaults_arg=(); [[ -f "$DEFAULTS" ]] && defaults_arg=(--defaults "$DEFAULTS")
  (cd "$dir" && exec "$BIN" -I"$n" --model + "${defaults_arg[@]}" --home "$LAT0,$lon,$ALT0,0" \
      --sysid $((n + 1)) --serial0 tcp:0 --speedup "$SPEEDUP" >"$dir/sitl.log" 2>&1) &
  pids+=($!)
  echo "copter$n: tcp:127.0.0.1:$((5760 + 10 * n)) sysid $((n + 1)) home $LAT0,$lon dir $dir"
done
wait
