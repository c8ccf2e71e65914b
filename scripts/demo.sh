#!/usr/bin/env bash
# The main job: the simulated fleet demo. Installs and checks the build's needs (setup.sh),
# fetches the everyday objects (cached; the demo falls back to a generated textured object when
# the fetch fails), builds the workspace in the `checked` profile (the same build the test
# command uses), then runs the planning server, a generative worker and three simulated UR5
# agents in one process (each its own Zenoh session on loopback). Datasets go to
# out/demo/<robot>/, the server's archive to out/demo/server/, the live view to out/demo/demo.rrd
# (open it with `rerun out/demo/demo.rrd`). The build has the `rerun` feature, as the test
# command's, so the two share it. Ends with the PATH line that puts
# the binaries (planner_server, sim_agent) on the shell's PATH for the README's other commands.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
source scripts/setup.sh
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/osvp-target}"
out="${1:-out/demo}"
mkdir -p "$out"
if bash scripts/fetch_assets.sh; then
  objects="duck,mug,soccerball"
else
  echo "assets unavailable: the fleet uses generated textured objects instead"
  objects="generated"
fi
cargo build --profile checked --workspace --locked --features rerun
bin="$CARGO_TARGET_DIR/checked"
"$bin/sim_agent" demo --robots 3 --objects "$objects" --out "$out" --rerun "$out/demo.rrd"
echo
echo "To run the README's other commands (planner_server, sim_agent) from this shell:"
echo "  export PATH=\"$bin:\$PATH\""
