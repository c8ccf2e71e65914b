#!/usr/bin/env bash
# The project's test command: installs build needs, then format check, clippy (-D warnings) and
# every test of the workspace. The cargo target directory lives outside the clone so repeated
# runs (and CI) reuse it.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/osvp-target}"
# The real assets are used by some tests when present; fetching them is allowed to fail
# (tests then use procedurally generated objects).
bash scripts/fetch_assets.sh || echo "assets not fetched: tests use generated objects"
cargo fmt --all -- --check
cargo clippy --workspace --all-targets --locked -- -D warnings
cargo test --workspace --locked -- --test-threads 2
