#!/usr/bin/env bash
# Copy a reproduction run (bench/reproduce_paper.sh OUT) into docs/results, the run docs/results.md reports:
# the CSV, JSON and PNG files and runtime.txt, keeping the folder layout.  Then regenerate the tables with
#     .venv/bin/python bench/results_tables.py docs/results
# and paste them into docs/results.md (tests/docs/test_results_doc.py checks that they match).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SRC="${1:?usage: bench/publish_results.sh OUT}"
DST="$ROOT/docs/results"
rm -rf "$DST"
mkdir -p "$DST"
(cd "$SRC" && find . -type f \( -name '*.csv' -o -name '*.json' -o -name '*.png' -o -name 'runtime.txt' \) -print0) |
    while IFS= read -r -d '' f; do mkdir -p "$DST/$(dirname "$f")"; cp "$SRC/$f" "$DST/$f"; done
# Absolute paths of this machine are of no use to readers: make them relative to the repository.
find "$DST" -name '*.json' -print0 | xargs -0 sed -i "s#$ROOT/##g"
echo "copied $(find "$DST" -type f | wc -l) files to $DST"
