#!/usr/bin/env bash
# The over-the-serial-links table of docs/identification.md: for each seed, the tk3 HIL
# (`pam-station hil --model realistic --seed N`), the joint calibration on motion capture, then
# `identify --link serial` on the real chain (NatNet + the board's IMU through the UKF). Prints
# one `identify --json` line per seed (the plant's truth is `identify --model realistic --state
# mocap --seed N --no-write --json`'s); writes no identified file.
# Real time: about two and a half minutes per seed.
#
#   scripts/identify-hil-seeds.sh [SEED…]   (from the repository's root; builds the binary)
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet --bin pam-station
pam=${CARGO_TARGET_DIR:-target}/release/pam-station
work=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null; rm -rf "$work"' EXIT
for seed in "${@:-1 2 3 4 5}"; do
  for s in $seed; do
    "$pam" hil --model realistic --seed "$s" --arm-baud 1000000 >"$work/ports" 2>"$work/hil.err" &
    hil=$!
    while [ "$(wc -l <"$work/ports")" -lt 4 ]; do sleep 0.2; done
    port() { sed -n "s/^$1: //p" "$work/ports"; }
    "$pam" calibrate --arm "$(port arm)" --mocap "$(port natnet)" --out "$work/cal.toml" >/dev/null
    "$pam" identify --link serial --vtol "$(port vtol)" --arm "$(port arm)" \
      --natnet "$(port natnet)" --truth "$(port truth)" --calibration "$work/cal.toml" \
      --no-write --json --quiet || echo "seed $s: exit $?" >&2
    kill "$hil"; wait "$hil" 2>/dev/null || true
  done
done
