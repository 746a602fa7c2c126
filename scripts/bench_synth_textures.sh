#!/usr/bin/env bash
# Times `facerig-usd synth` with skin textures for a test-sized and the full database and
# prints a table (docs/textures-synth.md). Writes under ${BENCH_DIR:-/tmp/facerig-bench-textures}
# and removes it; KEEP_FULL=DIR keeps the full database at DIR instead (e.g. data/synth).
#
#   bash scripts/bench_synth_textures.sh            # 4 and 178 subjects at 512
#   RES=1024 SUBJECTS="4" bash scripts/bench_synth_textures.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --locked --ignore-rust-version -p facerig-cli >&2
bin=target/release/facerig-usd
dir="${BENCH_DIR:-/tmp/facerig-bench-textures}"
res="${RES:-512}"
rm -rf "$dir"; mkdir -p "$dir"
"$bin" template info >/dev/null   # warm the template cache: not part of the timing
echo "| subjects | res | texture maps | seconds | s / subject | size | textures size | check (s) |"
echo "|---|---|---|---|---|---|---|---|"
for n in ${SUBJECTS:-4 178}; do
  out="$dir/db$n"
  if [ "$n" = 178 ] && [ -n "${KEEP_FULL:-}" ]; then out="$KEEP_FULL"; fi
  t0=$(date +%s.%N)
  "$bin" synth --subjects "$n" --seed 1 --out "$out" --force --texture-res "$res" 2>"$dir/log$n" >/dev/null
  t1=$(date +%s.%N)
  "$bin" dataset check "$out" >/dev/null
  t2=$(date +%s.%N)
  maps=$(grep -o '[0-9]* texture maps' "$dir/log$n" | cut -d' ' -f1)
  size=$(du -sh "$out" | cut -f1)
  tsize=$(du -shc "$out"/subjects/*/textures | tail -1 | cut -f1)
  printf "| %s | %s | %s | %.1f | %.2f | %s | %s | %.1f |\n" "$n" "$res" "$maps" "$(awk "BEGIN{print $t1 - $t0}")" \
    "$(awk "BEGIN{print ($t1 - $t0) / $n}")" "$size" "$tsize" "$(awk "BEGIN{print $t2 - $t1}")"
done
rm -rf "$dir"
