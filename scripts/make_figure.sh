#!/usr/bin/env bash
# Regenerate the README's figure and table (docs/demo.png, docs/demo_table.txt) from `vsao demo`.
set -euo pipefail
cd "$(dirname "$0")/.."
out=$(mktemp -d)
vsao demo --out "$out" | grep -v "^wrote " | tee "$out/table.txt"
mkdir -p docs
cp "$out/demo.png" docs/demo.png
{ echo "# vsao demo, $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) cores, $(date -u +%F)"; cat "$out/table.txt"; } > docs/demo_table.txt
rm -rf "$out"
