#!/usr/bin/env bash
# Assembly checks of `generate` (default blendshapes) on sampled identities and on
# neutral scans of the synthetic database: assembled rig vs the input as given (the
# neutral's own secondary parts with the method's secondary offsets). docs/assembly.md.
#   bash scripts/measure_assembly.sh [OUT_DIR]   (needs target/release/facerig-usd)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/assembly-measure}
bin=target/release/facerig-usd
mkdir -p "$out"
runs=()
for seed in 1 2 3; do
  FACERIG_ASSEMBLY_INPUT_CHECKS=1 "$bin" generate --seed "$seed" --out "$out/seed$seed" --force 2>/dev/null >/dev/null
  runs+=("$out/seed$seed")
done
for s in S0001 S0002 S0003; do
  if [ -f "data/synth/subjects/$s/neutral.ply" ]; then
    FACERIG_ASSEMBLY_INPUT_CHECKS=1 "$bin" generate --scan "data/synth/subjects/$s/neutral.ply" --out "$out/$s" --force 2>/dev/null >/dev/null
    runs+=("$out/$s")
  fi
done
python3 - "${runs[@]}" <<'PY'
import json, sys
checks = ["teeth_through_lips", "eyeballs_through_lids", "lid_gap_at_blink", "lash_to_lid", "lid_eyeball_contact"]
print("| subject | rig | " + " | ".join(checks) + " | assembly checks | assembly s |")
print("|---|---|" + "---|" * (len(checks) + 2))
for d in sys.argv[1:]:
    r = json.load(open(d + "/report.json"))
    a = r["assembly"]
    for key, label in [("input_checks", "as given"), ("checks", "assembled")]:
        c = a[key]
        cells = []
        for k in checks:
            x = c[k]
            pts = f", {x['points']} pts" if x.get("points") is not None else ""
            cells.append(f"{x['value_mm']:.2f} mm{pts}, {len(x['failing_poses'])} failing" if x["failing_poses"] else f"{x['value_mm']:.2f} mm{pts}, ok")
        t = f"{r['timings']['assembly_s']:.2f}" if key == "checks" else ""
        print(f"| {d.split('/')[-1]} | {label} | " + " | ".join(cells) + f" | {'pass' if c['assembly_pass'] else 'fail'} | {t} |")
PY
