#!/usr/bin/env bash
# System part of the render validation's setup (validation/, docs/validation.md): Mitsuba's
# llvm_ad_rgb variant (drjit 1.5.0) needs LLVM 19 — Debian 12's libllvm19 from bookworm/main
# (LLVM 14 is refused, 15 and 16 abort at the first render). Idempotent: does nothing when
# the library is already there. Runs as root (CI) or through sudo. The Python packages come
# from requirements-validation.txt via scripts/python-env.sh.
set -euo pipefail
have() { compgen -G "/usr/lib/*-linux-gnu/libLLVM-19.so*" >/dev/null || compgen -G "/usr/lib/llvm-19/lib/libLLVM*.so*" >/dev/null; }
if have; then
  exit 0
fi
SUDO=""
if [[ "$(id -u)" != 0 ]]; then
  command -v sudo >/dev/null || { echo "validation-setup: libllvm19 missing and not root (no sudo): install it, or renders fall back to scalar_rgb" >&2; exit 1; }
  SUDO="sudo"
fi
export DEBIAN_FRONTEND=noninteractive
if ! $SUDO apt-get install -y --no-install-recommends libllvm19 >/dev/null 2>&1; then
  $SUDO apt-get update -qq
  $SUDO apt-get install -y --no-install-recommends libllvm19 >/dev/null
fi
have && echo "validation-setup: libllvm19 installed" >&2
