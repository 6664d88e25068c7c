#!/bin/sh
# Instructions per policy step under callgrind (deterministic), with the zero-step run
# subtracted so loading and setup do not count.
#   sh policy-core/benches/callgrind.sh            # N=2000 steps
#   N=5000 RUSTFLAGS="-C target-cpu=x86-64-v3" sh policy-core/benches/callgrind.sh
set -e
cd "$(dirname "$0")/../.."
N=${N:-2000}
cargo build --quiet --release -p policy-core --example step_loop
BIN=target/release/examples/step_loop
count() {
  valgrind --tool=callgrind --callgrind-out-file=/dev/null "$BIN" "$1" "$2" 2>&1 \
    | sed -n 's/.*Collected : *\([0-9]*\).*/\1/p'
}
MACS=41216
for blob in deployed-int8 deployed-f32; do
  f=policy-core/tests/data/$blob.blob
  base=$(count "$f" 0)
  run=$(count "$f" "$N")
  awk -v b="$base" -v r="$run" -v n="$N" -v m="$MACS" -v name="$blob" 'BEGIN {
    per = (r - b) / n
    printf "%-14s %10.0f instructions/step  %6d MACs/step  %5.3f instructions/MAC\n", name, per, m, per / m
  }'
done
