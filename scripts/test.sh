#!/usr/bin/env bash
# The project's test command: installs and checks the build's needs (setup.sh), fetches the
# assets, then format check, clippy (-D warnings) and every test of the workspace. Everything
# builds in the `checked` profile, the demo's, so after the demo only the test harnesses
# compile. The cargo target directory lives outside the clone so repeated runs (and CI) reuse it.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
source scripts/setup.sh
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/osvp-target}"
# The real assets are used by some tests when present; fetching them is allowed to fail
# (tests then use procedurally generated objects).
bash scripts/fetch_assets.sh || echo "assets not fetched: tests use generated objects"
# The shared target dir only grows (each test binary is large, a new one per changed build;
# incremental caches): drop what no build has written for a week. A build that still wants a
# dropped file just makes it again.
for profile in checked debug; do
  dir="$CARGO_TARGET_DIR/$profile"
  [ -d "$dir" ] || continue
  find "$dir/deps" -maxdepth 1 -type f -perm -u+x -size +20M -mtime +7 -delete 2>/dev/null || true
  find "$dir/incremental" -mindepth 1 -maxdepth 1 -mtime +7 -exec rm -rf {} + 2>/dev/null || true
done
cargo fmt --all -- --check
# One build: everything is built and tested with the `rerun` feature (the live view and its
# tests), as the demo builds it. The feature changes the features of shared dependencies (Zenoh,
# tokio, HiGHS' build script ...), so a second build without it would build them all again;
# the build without it differs only in live_view/off.rs and is type-checked and linted instead.
cargo clippy --profile checked --workspace --all-targets --locked -- -D warnings
cargo clippy --profile checked --workspace --all-targets --locked --features rerun -- -D warnings
cargo test --profile checked --workspace --locked --features rerun -- --test-threads 2
