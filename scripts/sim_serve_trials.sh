#!/usr/bin/env bash
# The README's `sim serve` workflow, N trials in a row against one server, as a lab runs it:
# the server in one process, each trial a `dmadrive run` in another (stock socketcand client,
# pyserial socket://), default thresholds. Prints one line per trial, the server's SYNC -> COMMAND
# latency for it (at the bench, and off the server's socket), and the tally.
#
#   scripts/sim_serve_trials.sh PERIOD_MS N [CLOCK]     e.g. scripts/sim_serve_trials.sh 5 5
set -euo pipefail
P=${1:?period in ms}; N=${2:?number of trials}; CLOCK=${3:-realtime}
PY=${PYTHON:-python3}
D=$(mktemp -d)
printf '[bench]\nstart_angle_rad = -0.3\n' > "$D/bench.toml"
$PY -m dmadrive sim serve --can-port 0 --prms-port 0 --json --mode sda-sun --period-ms "$P" --clock "$CLOCK" \
    --config "$D/bench.toml" > "$D/serve.out" 2> "$D/serve.err" &
SERVE=$!
trap 'kill -TERM $SERVE 2>/dev/null || true' EXIT
# ready when its first line is out; a server that dies or never gets there is one line, exit 2
for _ in $(seq 1 300); do
  [ -s "$D/serve.out" ] && break
  if ! kill -0 "$SERVE" 2>/dev/null; then echo "error: sim serve did not start: $(tail -n 1 "$D/serve.err")" >&2; exit 2; fi
  sleep 0.2
done
[ -s "$D/serve.out" ] || { echo "error: sim serve not ready within 60 s" >&2; exit 2; }
$PY - "$D" <<'PYEOF'
import json, sys
d = sys.argv[1]
info = json.loads(open(f"{d}/serve.out").readline())
open(f"{d}/host.toml", "w").write(
    '[bench]\nstart_angle_rad = -0.3\n[backend]\nkind = "hardware"\n'
    f'[can]\ninterface = "socketcand"\nchannel = "can0"\noptions = {{host = "127.0.0.1", port = {info["can_port"]}}}\n'
    f'[prms]\nurl = "{info["prms_url"]}"\n')
PYEOF
completed=0
for i in $(seq 1 "$N"); do
  rc=0
  $PY -m dmadrive run sda-sun --config "$D/host.toml" --period-ms "$P" --yes --out "$D/runs" --no-plots --json \
      > "$D/r$i.json" 2>/dev/null || rc=$?
  [ "$rc" = 0 ] && completed=$((completed + 1))
  # the server reports the session once it has seen the host leave
  for _ in $(seq 1 50); do [ "$(grep -c '"session"' "$D/serve.out")" -ge "$i" ] && break; sleep 0.1; done
  $PY - "$D/r$i.json" "$i" "$rc" "$D/serve.out" <<'PYEOF'
import json, sys
sessions = [json.loads(x) for x in open(sys.argv[4]) if '"session"' in x]
if len(sessions) >= int(sys.argv[2]):
    lat = sessions[int(sys.argv[2]) - 1]["latency"]
    f = lambda x: "-" if x is None else f"{x:.3f}"
    print(f"  bench: {lat['cycles']} cycles, {lat['on_time']} on time, {lat['late']} late, "
          f"{lat['unanswered']} unanswered; SYNC->COMMAND p50/p99/max {f(lat['p50_ms'])}/{f(lat['p99_ms'])}/"
          f"{f(lat['max_ms'])} ms (off the socket {f(lat['socket_p50_ms'])}/{f(lat['socket_p99_ms'])}/"
          f"{f(lat['socket_max_ms'])}; SYNC written {f(lat['written_p50_ms'])}/{f(lat['written_p99_ms'])}/"
          f"{f(lat['written_max_ms'])})")
    h = lat["histogram_0_1ms"]
    print("  at the bench, per 0.1 ms: " + " ".join(f"{i / 10:.1f}:{n}" for i, n in enumerate(h) if n))
d = json.load(open(sys.argv[1]))
t = d["trials"][0] if d.get("trials") else None
if t is None:
    print(f"trial {sys.argv[2]}: exit {sys.argv[3]}: {d.get('error')}")
else:
    f = lambda x, s: "—" if x is None else s.format(x)
    print(f"trial {sys.argv[2]}: exit {sys.argv[3]} {t['status']}{': ' + t['reason'] if t['reason'] else ''}; "
          f"v_c {f(t['contact_speed_m_s'], '{:.3f}')} m/s, peak {f(t['peak_force_n'], '{:.1f}')} N, "
          f"model {f(t['model_peak_force_n'], '{:.1f}')} N, missed {t['missed_cycles']} of {t['cycles']} cycles")
PYEOF
done
echo "T = $P ms ($CLOCK): $completed of $N trials completed (load average: $(cut -d' ' -f1-3 /proc/loadavg))"
[ "$completed" = "$N" ] || exit 1  # a failed trial is not exit 0
