#!/usr/bin/env bash
# Install what the cross-platform checks need and run them:
#   wine (Debian's wine64) to run the Windows build of the FMI 3.0 C host
#   (tests/native_host/host3.c) on the Windows FMUs, and zig (pip install
#   ziglang) to cross-compile both.  Run from anywhere, as root for apt-get.
#
#   bash tests/native_host/run_wine_check.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
if ! command -v wine >/dev/null 2>&1 && ! command -v wine64 >/dev/null 2>&1; then
    apt-get update -q
    apt-get install -y -q wine64
fi
python -m pip install --quiet ziglang
python -m pytest -q -rs -s tests/test_fmi3.py -k "wine or platform or cross"
