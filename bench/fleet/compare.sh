#!/usr/bin/env bash
# Four stations on one remote learner against the same four seeds in one process (issue 29):
# residual RL on the sim Rotate task, latent variant, one shared sim codec.
#   bench/fleet/compare.sh [transitions per seed, default 1000] [out dir, default /tmp/dexloop-fleet-compare]
# Writes <out>/summary.json, <out>/single/rotate_latent.json and <out>/fleet/station-<k>/rotate_latent.json
# (bench/fleet/compare/ keeps those of the run in bench/fleet/README.md).
set -euo pipefail
cd "$(dirname "$0")/../.."
transitions=${1:-1000}
out=${2:-/tmp/dexloop-fleet-compare}
bin=${DEXLOOP:-${CARGO_TARGET_DIR:-target}/release/dexloop}
rm -rf "$out" && mkdir -p "$out/fleet"
# Evaluate every 500 transitions (20 trials), so both runs give a curve.
printf '[rl]\neval_every_transitions = 500\n' > "$out/session.toml"
session=(--session "$out/session.toml")
joint_at=$((transitions * 3 / 4))

echo "single process: seeds 0..3, one learner per seed"
SECONDS=0
"$bin" "${session[@]}" rl experiment --task rotate --variant latent --seeds 4 --transitions "$transitions" \
    --joint-at "$joint_at" --out "$out/single" > "$out/single.log" 2>&1
echo "  ${SECONDS} s"

port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
endpoint="tcp/127.0.0.1:$port"
cat > "$out/fleet/learner.toml" <<TOML
name = "compare"
id = "learner-a"
connect = ["$endpoint"]
stations = ["station-0", "station-1", "station-2", "station-3"]
TOML
"$bin" fleet router --listen "$endpoint" > "$out/fleet/router.log" 2>&1 &
router=$!
sleep 1
"$bin" "${session[@]}" learner serve --fleet "$out/fleet/learner.toml" --state "$out/fleet/learner" --seed 0 \
    > "$out/fleet/learner.log" 2>&1 &
learner=$!
trap 'kill $learner $router 2> /dev/null || true' EXIT
echo "fleet: four stations (seeds 0..3) on one learner"
SECONDS=0
pids=()
for k in 0 1 2 3; do
    cat > "$out/fleet/station-$k.toml" <<TOML
name = "compare"
id = "station-$k"
connect = ["$endpoint"]
learner = "learner-a"
outbox = "outbox/station-$k"
TOML
    "$bin" "${session[@]}" rl experiment --task rotate --variant latent --seeds 1 --first-seed "$k" \
        --transitions "$transitions" --joint-at "$joint_at" --codec "$out/single/codec" \
        --out "$out/fleet/station-$k" --fleet "$out/fleet/station-$k.toml" > "$out/fleet/station-$k.log" 2>&1 &
    pids+=($!)
done
for p in "${pids[@]}"; do wait "$p"; done
echo "  ${SECONDS} s"
"$bin" fleet status --fleet "$out/fleet/learner.toml" --json > "$out/fleet/status.json" || true

python3 - "$out" <<'PY'
import json, sys, pathlib
out = pathlib.Path(sys.argv[1])
def curves(report):
    return {r["seed"]: [(p["transitions"], p["success_rate"]) for p in r["curve"]] for r in report["runs"]}
single = curves(json.load(open(out / "single/rotate_latent.json")))
fleet = {}
for k in range(4):
    fleet.update(curves(json.load(open(out / f"fleet/station-{k}/rotate_latent.json"))))
rows = []
for seed in sorted(single):
    rows.append(f"seed {seed}: single {single[seed]}  fleet {fleet.get(seed)}")
points = sorted({t for c in single.values() for t, _ in c})
mean = lambda cs, t: sum(dict(c).get(t, float('nan')) for c in cs.values()) / len(cs)
summary = {str(t): {"single": mean(single, t), "fleet": mean(fleet, t)} for t in points}
print("\n".join(rows))
print(json.dumps(summary, indent=1))
json.dump({"single": single, "fleet": fleet, "mean_success": summary}, open(out / "summary.json", "w"), indent=1)
PY
