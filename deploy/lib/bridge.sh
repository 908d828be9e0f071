# Sourced by the deploy scripts of a run split across hosts (docs/ARCHITECTURE.md, "Across
# hosts"): this host's bus bridge, and on a worker host the run's config from its learner host.

# Starts this host's bus bridge of the run in CONFIG on SIDE (learner or workers), its log in
# LOG, and waits until it has joined the bus; sets bridge_pid. Usage: start_bridge BIN CONFIG SIDE LOG
start_bridge() {
  local bin=$1 config=$2 side=$3 log=$4
  "$bin/bus-bridge" run --config "$config" --side "$side" >>"$log" 2>&1 &
  bridge_pid=$!
  for _ in $(seq 300); do
    grep -q 'bridge on ' "$log" && return 0
    kill -0 "$bridge_pid" 2>/dev/null || break
    sleep 0.1
  done
  echo "the bus bridge did not start; $log ends with:" >&2
  tail -5 "$log" >&2
  return 1
}

# Stops the bridge that start_bridge started.
stop_bridge() {
  [ -n "${bridge_pid:-}" ] || return 0
  kill -INT "$bridge_pid" 2>/dev/null || true
  wait "$bridge_pid" 2>/dev/null || true
  bridge_pid=""
}

# Fetches the config of the run served by the learner host (RUN, or the only one served; may
# be empty), with this host's [bridge] section, into OUT.
# Usage: fetch_run_config BIN LEARNER_HOST PORT LAB_KEY RUN OUT
fetch_run_config() {
  local bin=$1 host=$2 port=$3 key=$4 run=$5 out=$6
  "$bin/bus-bridge" fetch-config --learner-host "$host" --port "$port" \
    ${key:+--lab-key "$key"} ${run:+--run "$run"} --wait-s 30 --out "$out"
}

# The value of KEY in SECTION of the TOML file FILE (first match, quotes removed).
toml_value() {
  sed -n "/^\[$2\]/,/^\[/s/^$3 = \"\{0,1\}\([^\"]*\)\"\{0,1\}$/\1/p" "$1" | head -1
}
