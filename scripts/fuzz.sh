#!/usr/bin/env bash
# The readers' fuzz campaign: every target of rust/fuzz for EXECS mutated inputs (default
# 10 M), niced, one after the other; one JSON line per target in out/fuzz/results.jsonl
# (execs, seconds, execs/s, crashes), crashing inputs under out/fuzz/crashes/.
#   bash scripts/fuzz.sh [EXECS] [TARGET...]
# A found crash: copy its input into rust/fuzz/corpus/<target>/ (the CI test replays it),
# fix the reader, re-run. CI runs a short share: cargo test -p facerig-fuzz.
set -euo pipefail
cd "$(dirname "$0")/.."
execs=${1:-10000000}
shift || true
cargo build --release --ignore-rust-version -p facerig-fuzz >&2
bin=target/release/facerig-fuzz
targets=("$@")
[ ${#targets[@]} -gt 0 ] || mapfile -t targets < <($bin list)
mkdir -p out/fuzz
for t in "${targets[@]}"; do
  nice -n 19 $bin run "$t" --execs "$execs" --seed "${FUZZ_SEED:-1}" --crashes out/fuzz/crashes | tee -a out/fuzz/results.jsonl || true
done
