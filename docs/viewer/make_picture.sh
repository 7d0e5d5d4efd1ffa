#!/bin/sh
# The README's viewer picture, docs/viewer/demo_view.png: the page `gpmap3d demo` writes
# (map.html), photographed in headless Chromium by the code the browser tests use
# (gpmap3d.viewer.screenshot; Debian: apt-get install chromium). Run from the repository.
set -e
OUT=${1:-demo_out}
.venv/bin/gpmap3d demo --out "$OUT" --no-progress
.venv/bin/python -m gpmap3d.viewer.screenshot "$OUT/map.html" docs/viewer/demo_view.png
