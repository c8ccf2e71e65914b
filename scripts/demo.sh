#!/usr/bin/env bash
# The main job: fetches the everyday objects (cached; falls back to a generated object when the
# fetch fails), builds in release and plans views and path for them.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/osvp-target}"
out="${1:-out/demo}"
mkdir -p "$out"
cargo build --release -p planner_server -p sim_agent
bin="$CARGO_TARGET_DIR/release"
if bash scripts/fetch_assets.sh; then
  objects=(duck soccerball mug)
else
  echo "assets unavailable: planning for a generated textured object instead"
  "$bin/sim_agent" generate-object --out "$out/generated.obj"
  objects=("$out/generated.obj")
fi
for obj in "${objects[@]}"; do
  name="$(basename "$obj" .obj)"
  echo "== $name"
  "$bin/planner_server" plan --mesh "$obj" --out "$out/$name.plan.json"
done
echo "plans written to $out"
