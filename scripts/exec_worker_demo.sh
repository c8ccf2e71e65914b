#!/usr/bin/env bash
# The fleet with an exec generative worker, as separate processes of the product binaries:
# `planner_server serve`, `planner_server worker --exec '<script>'` and `sim_agent fleet`.
# The exec script stands in for an image-to-3D model: it reads request.json, copies the
# robot's object from the simulated world into $OSVP_OUTPUT (world frame, so it says so in
# frame.json) and reports progress. Prints every job record; exits non-zero unless every job
# is done with the proxy from the worker.
#   bash scripts/exec_worker_demo.sh [OUT] [ROBOTS]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/osvp-target}"
out="$(realpath -m "${1:-out/exec-demo}")"
robots="${2:-2}"
# The whole workspace, as the Quick start builds it (a package subset resolves other features
# and would rebuild the dependencies).
cargo build --profile checked --workspace --locked --features rerun
bin="$CARGO_TARGET_DIR/checked"
rm -rf "$out" && mkdir -p "$out"
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])' 2>/dev/null || echo 7461)
ep="tcp/127.0.0.1:$port"
pids=()
trap 'kill "${pids[@]}" 2>/dev/null || true' EXIT
"$bin/planner_server" serve --listen "$ep" --state-dir "$out/server" --views 64 >"$out/server.log" 2>&1 &
pids+=($!)
# The stand-in model (any image-to-3D command goes here).
cat >"$out/model.sh" <<EOF
robot=\$(sed -n 's/.*"robot": *"\([^"]*\)".*/\1/p' "\$OSVP_INPUT/request.json")
echo progress 0.1
sleep 1
cp "$out/fleet/world/\$robot/"* "\$OSVP_OUTPUT/" && mv "\$OSVP_OUTPUT/object.obj" "\$OSVP_OUTPUT/mesh.obj"
echo '{"frame": "world"}' > "\$OSVP_OUTPUT/frame.json"
echo progress 1
EOF
"$bin/planner_server" worker --connect "$ep" --id gpu0 --slots 2 --timeout 30m \
  --exec "sh $out/model.sh" >"$out/worker.log" 2>&1 &
pids+=($!)
"$bin/sim_agent" fleet --connect "$ep" --robots "$robots" --objects generated --out "$out/fleet"
"$bin/planner_server" status --connect "$ep" --key 'osvp/server/*/jobs/*/*' | tee "$out/jobs.txt"
done=$(grep -c '"stage":"Done"' "$out/jobs.txt" || true)
by_worker=$(grep -c '"proxy_backend":"worker:gpu0"' "$out/jobs.txt" || true)
echo "jobs done: $done of $robots, proxies from the exec worker: $by_worker"
[ "$done" = "$robots" ] && [ "$by_worker" = "$robots" ]
