# Sourced by run-sim.sh and worker-host.sh: a sim worker that crashes is restarted (up to 5
# times) while the process that bounds the run on this host lives (the learner, or this host's
# bus bridge); its sequence numbers go on, and the learner keeps what it stored of the
# unfinished episode. A worker that keeps dying leaves worker-I.failed in the run folder and,
# if STOP_PID is given, interrupts it (a learner would otherwise wait for it forever).
# Usage: supervise I BIN DIR ALIVE_PID [STOP_PID]
supervise() {
  local i=$1 bin=$2 dir=$3 alive=$4 stop=${5:-} restarts=0 child rc
  trap 'kill -INT "$child" 2>/dev/null; wait "$child"; exit 0' INT TERM
  while :; do
    "$bin/sim-worker" --config "$dir/config.toml" --worker "$i" >>"$dir/worker-$i.log" 2>&1 &
    child=$!
    rc=0; wait "$child" || rc=$?
    [ "$rc" = 0 ] && return 0
    kill -0 "$alive" 2>/dev/null || return "$rc"
    restarts=$((restarts + 1))
    if [ "$restarts" -gt 5 ]; then
      echo "run-sim.sh: worker $i died $restarts times; not restarting it again" | tee -a "$dir/worker-$i.log" >&2
      : >"$dir/worker-$i.failed"
      [ -z "$stop" ] || kill -INT "$stop" 2>/dev/null || true
      return "$rc"
    fi
    echo "run-sim.sh: worker $i exited with status $rc; restarting it ($restarts/5)" | tee -a "$dir/worker-$i.log" >&2
    sleep 1
  done
}
