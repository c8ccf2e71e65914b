#!/usr/bin/env bash
# The main job: the simulated fleet demo. Fetches the everyday objects (cached; the demo falls
# back to a generated textured object when the fetch fails), builds in release, then runs the
# planning server and three simulated UR5 agents in one process (each its own Zenoh session on
# loopback). Datasets go to out/demo/<robot>/, the server's archive to out/demo/server/.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/osvp-target}"
out="${1:-out/demo}"
mkdir -p "$out"
cargo build --release --workspace
bin="$CARGO_TARGET_DIR/release"
if bash scripts/fetch_assets.sh; then
  objects="duck,mug,soccerball"
else
  echo "assets unavailable: the fleet uses generated textured objects instead"
  objects="generated"
fi
"$bin/sim_agent" demo --robots 3 --objects "$objects" --out "$out"
