#!/usr/bin/env bash
# `make demo`: write the demo session and open it (a screenshot when there is no display).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-demo_session}
rm -f "$out/screenshot.png"  # this script's own file: demo replaces only what it wrote itself
.venv/bin/python main.py demo "$out"
if [ -n "${DISPLAY:-}" ] || [ -n "${WAYLAND_DISPLAY:-}" ]; then
  exec .venv/bin/python main.py open "$out"
fi
echo "demo: no display; rendering the window to $out/screenshot.png" >&2
exec scripts/with_display.sh .venv/bin/python main.py open "$out" --screenshot "$out/screenshot.png"
