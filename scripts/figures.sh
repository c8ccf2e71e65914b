#!/usr/bin/env bash
# Regenerates the README's pictures under docs/ with the project's own commands (the same
# `checked` build as the Quick start): a small evaluation (`sim_agent eval`, setraw-uni-com
# against uniform and random views) gives the plan overview (the renderer's picture of the GLB
# scene: object, candidates, selected frusta, path), a dataset whose captured frames become a
# contact sheet (`sim_agent montage`), and the coverage plot (plotters). Deterministic: the
# same build gives the same pictures. Usage: bash scripts/figures.sh [OUT_DIR, default docs]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
source scripts/setup.sh
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/osvp-target}"
out="${1:-docs}"
if bash scripts/fetch_assets.sh; then
  object="duck"
else
  echo "assets unavailable: the pictures use the generated textured object"
  object="generated"
fi
cargo build --profile checked --workspace --locked --features rerun
bin="$CARGO_TARGET_DIR/checked"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
"$bin/sim_agent" eval --objects "$object" --alphas 1,3,6,10 \
  --planners setraw-uni-com,uniform,random --datasets --test-views 4 --out "$work/eval" >/dev/null
mkdir -p "$out"
"$bin/sim_agent" montage "$work/eval/scenes/${object}_setraw-uni-com_a6.png" \
  --columns 1 --tile-width 560 --out "$out/plan-overview.png"
"$bin/sim_agent" montage "$work/eval/datasets/$object/setraw-uni-com_a6" \
  --columns 6 --tile-width 160 --per-dataset 12 --out "$out/captured-frames.png"
"$bin/sim_agent" montage "$work/eval/plots/coverage_at_3.png" \
  --columns 1 --tile-width 640 --out "$out/eval-coverage.png"
ls -l "$out"/*.png
