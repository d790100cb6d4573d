#!/usr/bin/env bash
# Checks that two builds of pam-station give the same results: `compare --json` on both models,
# `fly --json` of a fixed seed, and that flight's record (every column but the measured
# compute time, and the header lines naming the software and date).
#
#   scripts/same-output.sh OLD_BINARY NEW_BINARY
#
# For a refactor that must not change behaviour: build the old commit's binary, copy it aside,
# build the new one, run this. Exit 0 when everything matches.
#
# `compare` runs on one core: before 55085d5 it averaged the seeds in the order its threads
# finished, so its last digits varied from run to run; on one core that order is the jobs'
# order, which is what it uses since.
set -euo pipefail
old=$1 new=$2
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
fail=0
same() { if cmp -s "$dir/old.$1" "$dir/new.$1"; then echo "same: $2"; else echo "DIFFERENT: $2"; fail=1; fi; }
for who in old new; do
  bin=${!who}
  pin=(); command -v taskset >/dev/null && pin=(taskset -c 0)
  "${pin[@]}" "$bin" compare --json >"$dir/$who.ideal" 2>/dev/null
  "${pin[@]}" "$bin" compare --model realistic --json >"$dir/$who.realistic" 2>/dev/null
  "$bin" fly -t b --model realistic --seed 2 --json --record "$dir/$who-flight.rrd" >"$dir/$who.fly" 2>/dev/null
  "$bin" inspect "$dir/$who-flight.rrd" --json >"$dir/$who.inspect"
  # The record without its software and date lines and without the measured compute time.
  python3 - "$dir/$who-flight.rec" >"$dir/$who.record" <<'PY'
import csv, gzip, sys
# A record is gzip text since 2026-12-25, plain text before.
raw = open(sys.argv[1], "rb").read()
text = gzip.decompress(raw).decode() if raw[:2] == b"\x1f\x8b" else raw.decode()
rows = [l for l in text.splitlines(True) if not l.startswith(("# software:", "# date:"))]
body = [l for l in rows if not l.startswith("#")]
head = [l for l in rows if l.startswith("#")]
sys.stdout.writelines(head)
r = list(csv.reader(body))
drop = r[0].index("compute_us")
w = csv.writer(sys.stdout, lineterminator="\n")
for row in r:
    w.writerow(row[:drop] + row[drop + 1:])
PY
done
same ideal "compare --json"
same realistic "compare --model realistic --json"
same fly "fly -t b --model realistic --seed 2 --json"
same inspect "inspect --json of its record"
same record "the record (but software, date and compute_us)"
exit $fail
