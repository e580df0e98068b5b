#!/usr/bin/env bash
# Start the console on the simulated rig in a real window on a virtual X display, take two
# screenshots once the sim rig is up, and check that the window shows the live panels: the
# console logged its first frame with every panel, the screen is a rich picture (not a blank or
# an error box), and the two screenshots differ because the cameras and the timeline are live.
set -euo pipefail
cd "$(dirname "$0")/.."
out=$(mktemp -d /tmp/dexloop-console.XXXXXX)
display=":${DEXLOOP_XVFB_DISPLAY:-97}"
Xvfb "$display" -screen 0 1600x1000x24 -nolisten tcp >"$out/xvfb.log" 2>&1 &
xvfb=$!
trap 'kill "$xvfb" 2>/dev/null || true' EXIT
sleep 1
DISPLAY="$display" cargo run --release -q -- console --out "$out/recordings" --name ci --close-after-s 25 \
    2>"$out/console.log" &
app=$!
for _ in $(seq 1 120); do
    grep -q "first frame drawn" "$out/console.log" && break
    kill -0 "$app" 2>/dev/null || { cat "$out/console.log"; echo "console exited early"; exit 1; }
    sleep 0.5
done
grep -q "first frame drawn" "$out/console.log" || { cat "$out/console.log"; echo "no first frame"; exit 1; }
sleep 3
DISPLAY="$display" import -window root "$out/console-1.png"
sleep 1
DISPLAY="$display" import -window root "$out/console-2.png"
wait "$app"
colours=$(identify -format %k "$out/console-1.png")
changed=$(compare -metric AE "$out/console-1.png" "$out/console-2.png" null: 2>&1 || true)
echo "console window: $colours colours, $changed pixels changed in 1 s (screenshots in $out)"
[ "$colours" -gt 500 ] || { echo "the window shows no panels"; exit 1; }
[ "${changed%%[^0-9]*}" -gt 100 ] || { echo "the window is not live"; exit 1; }
