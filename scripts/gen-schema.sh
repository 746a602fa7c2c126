#!/usr/bin/env bash
# Regenerates usd_schema/generatedSchema.usda and usd_schema/plugInfo.json from
# usd_schema/schema.usda with usd-core's usdGenSchema (codeless: skipCodeGeneration).
# `--check` verifies that the committed files are up to date instead (exit 1 if not).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-.venv/bin/python}"
GEN="$("$PY" -c 'import pxr.Usd.usdGenSchema as m; print(m.__file__)')"
args=(--quiet)
[[ "${1:-}" == "--check" ]] && args+=(--validate)
# usdGenSchema warns about the C++ build files a codeless schema does not have.
"$PY" "$GEN" "${args[@]}" usd_schema/schema.usda usd_schema 2>&1 \
  | { grep -v -e 'is missing. Run usdInitSchema' -e '^#*$' -e 'USD_DISABLE_PRIM_DEFINITIONS_FOR_USDGENSCHEMA' || true; }
rc="${PIPESTATUS[0]}"
# A codeless schema has no library: fill the build-time placeholders of a fresh plugInfo.json.
if [[ "$rc" == 0 && "${1:-}" != "--check" ]]; then
  sed -i -e 's/"@PLUG_INFO_LIBRARY_PATH@"/""/' -e 's/"@PLUG_INFO_RESOURCE_PATH@"/"."/' \
    -e 's/"@PLUG_INFO_ROOT@"/"."/' usd_schema/plugInfo.json
fi
exit "$rc"
