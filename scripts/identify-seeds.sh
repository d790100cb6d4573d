#!/usr/bin/env bash
# The identification accuracy table of docs/identification.md: `identify` on the realistic
# model, seeds 1-5 (compare's), each estimate against the plant's truth. Writes no file.
#
#   scripts/identify-seeds.sh     (from the repository's root; builds the release binary)
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet --bin pam-station
pam=${CARGO_TARGET_DIR:-target}/release/pam-station
for seed in 1 2 3 4 5; do
  "$pam" identify --model realistic --seed "$seed" --json --no-write --quiet || echo "seed $seed: exit $?" >&2
done
