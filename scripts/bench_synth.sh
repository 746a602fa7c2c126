#!/usr/bin/env bash
# Times `facerig-usd synth` for a test-sized and the full database and prints a table
# (docs/synth.md). Writes under ${BENCH_DIR:-/tmp/facerig-bench-synth}, then removes it.
#
#   bash scripts/bench_synth.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --locked --ignore-rust-version -p facerig-cli >&2
bin=target/release/facerig-usd
dir="${BENCH_DIR:-/tmp/facerig-bench-synth}"
rm -rf "$dir"; mkdir -p "$dir"
"$bin" template info >/dev/null   # warm the template cache: not part of the timing
echo "| subjects | scans | seconds | size | check (s) |"
echo "|---|---|---|---|---|"
for n in 4 178; do
  t0=$(date +%s.%N)
  "$bin" synth --subjects "$n" --seed 1 --out "$dir/db$n" 2>"$dir/log$n" >/dev/null
  t1=$(date +%s.%N)
  "$bin" dataset check "$dir/db$n" >/dev/null
  t2=$(date +%s.%N)
  scans=$(grep -o '[0-9]* scans' "$dir/log$n" | cut -d' ' -f1)
  size=$(du -sh "$dir/db$n" | cut -f1)
  printf "| %s | %s | %.1f | %s | %.1f |\n" "$n" "$scans" "$(awk "BEGIN{print $t1 - $t0}")" "$size" "$(awk "BEGIN{print $t2 - $t1}")"
done
rm -rf "$dir"
