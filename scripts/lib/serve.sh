# Sourced by the scripts that serve a bundle and evaluate it (scripts/recipe/ab.sh,
# scripts/recipe/probe.sh, scripts/curves/ours.sh, scripts/results/figure3.sh):
#   serve_start BIN_DIR BUNDLE LOG   start offdyn-server with BUNDLE as model `m` (or, when
#                                    BUNDLE holds '=', the models NAME=DIR[,NAME=DIR...]) on
#                                    free loopback ports and wait until it is ready; sets
#                                    SERVE_ADDR (http://127.0.0.1:PORT) and SERVE_PID
#   serve_stop                       stop it (SIGTERM, then wait); safe to call twice
free_port() {
  python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'
}
SERVE_PID=""
serve_start() {
  local bin="$1" bundle="$2" log="$3" port mport
  port="$(free_port)"; mport="$(free_port)"
  local models="m=$bundle"
  [[ "$bundle" == *=* ]] && models="$bundle"
  "$bin/offdyn-server" --model "$models" --listen "127.0.0.1:$port" \
    --metrics-listen "127.0.0.1:$mport" --log warn >"$log" 2>&1 &
  SERVE_PID=$!
  SERVE_ADDR="http://127.0.0.1:$port"
  for _ in $(seq 1 240); do
    curl -fsS "http://127.0.0.1:$mport/ready" >/dev/null 2>&1 && return 0
    kill -0 "$SERVE_PID" 2>/dev/null || { echo "serve: offdyn-server exited; see $log" >&2; return 1; }
    sleep 0.5
  done
  echo "serve: offdyn-server not ready after 120 s; see $log" >&2
  return 1
}
serve_stop() {
  if [[ -n "$SERVE_PID" ]]; then
    kill -TERM "$SERVE_PID" 2>/dev/null || true
    wait "$SERVE_PID" 2>/dev/null || true
  fi
  SERVE_PID=""
}
