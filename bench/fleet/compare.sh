#!/usr/bin/env bash
# Four stations on one remote learner against the same four stations taking turns on one learner
# in one process (issue 29): residual RL on the sim Rotate task, latent variant, one sim codec.
#   bench/fleet/compare.sh [transitions per station, default 1000] [out dir, default
#   /tmp/dexloop-fleet-compare] [the fleet stations' clock: real (default) or virtual]
# Writes <out>/summary.json, <out>/shared/rotate_latent.json and <out>/fleet/station-<k>/rotate_latent.json
# (bench/fleet/compare/ keeps those of the runs in bench/fleet/README.md). SEPARATE=1 also runs each
# seed on its own learner (<out>/separate), the single-station method; REUSE_SHARED=1 keeps an
# earlier <out>/shared (the one-process run replays from its seeds); LEARNER_SEED=N seeds both runs'
# learner with N instead of 0 (CODEC=DIR: the sim codec of an earlier run); PLAY=rounds|at-once: how
# the one-process stations play (default turns, see `rl experiment --play`). The fleet stations record
# their training episodes and publish them to a dataset host as they go (dataset publish --every-s).
set -euo pipefail
cd "$(dirname "$0")/../.."
transitions=${1:-1000}
out=${2:-/tmp/dexloop-fleet-compare}
clock=${3:-real}
bin=${DEXLOOP:-${CARGO_TARGET_DIR:-target}/release/dexloop}
if [[ ${REUSE_SHARED:-0} == 1 && -f $out/shared/rotate_latent.json ]]; then
    rm -rf "$out/fleet" "$out/separate" && mkdir -p "$out/fleet"
else
    rm -rf "$out" && mkdir -p "$out/fleet"
fi
# Evaluate every 500 transitions (20 trials), so both runs give a curve.
printf '[rl]\neval_every_transitions = 500\n' > "$out/session.toml"
session=(--session "$out/session.toml")
joint_at=$((transitions * 3 / 4))
learner_seed=${LEARNER_SEED:-0}
codec=()
[[ -n ${CODEC:-} ]] && codec=(--codec "$CODEC")
station_codec=${CODEC:-$out/shared/codec}

if [[ ! -f $out/shared/rotate_latent.json ]]; then
    echo "one process: stations 0..3 on one learner seeded $learner_seed, playing ${PLAY:-turns} (virtual clock)"
    SECONDS=0
    "$bin" "${session[@]}" rl experiment --task rotate --variant latent --seeds 4 --shared-learner --play "${PLAY:-turns}" \
        --learner-seed "$learner_seed" --transitions "$transitions" --joint-at "$joint_at" "${codec[@]}" \
        --out "$out/shared" > "$out/shared.log" 2>&1
    echo "  ${SECONDS} s"
fi
if [[ ${SEPARATE:-0} == 1 ]]; then
    echo "one process: seeds 0..3, each on its own learner"
    SECONDS=0
    "$bin" "${session[@]}" rl experiment --task rotate --variant latent --seeds 4 --transitions "$transitions" \
        --joint-at "$joint_at" --codec "$station_codec" --out "$out/separate" > "$out/separate.log" 2>&1
    echo "  ${SECONDS} s"
fi

port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
endpoint="tcp/127.0.0.1:$port"
cat > "$out/fleet/learner.toml" <<TOML
name = "compare"
id = "learner-a"
connect = ["$endpoint"]
stations = ["station-0", "station-1", "station-2", "station-3"]
TOML
sed 's/^id = .*/id = "dataset-a"/' "$out/fleet/learner.toml" > "$out/fleet/dataset.toml"
"$bin" fleet router --listen "$endpoint" > "$out/fleet/router.log" 2>&1 &
router=$!
sleep 1
"$bin" "${session[@]}" learner serve --fleet "$out/fleet/learner.toml" --state "$out/fleet/learner" \
    --seed "$learner_seed" \
    > "$out/fleet/learner.log" 2>&1 &
learner=$!
"$bin" dataset serve --fleet "$out/fleet/dataset.toml" --root "$out/fleet/dataset" > "$out/fleet/dataset.log" 2>&1 &
dataset=$!
publishers=()
trap 'kill $learner $dataset $router "${publishers[@]}" 2> /dev/null || true' EXIT
echo "fleet: four stations (seeds 0..3, $clock clock) on one learner"
SECONDS=0
pids=()
for k in 0 1 2 3; do
    cat > "$out/fleet/station-$k.toml" <<TOML
name = "compare"
id = "station-$k"
connect = ["$endpoint"]
learner = "learner-a"
dataset = "dataset-a"
outbox = "outbox/station-$k"
TOML
    "$bin" "${session[@]}" rl experiment --task rotate --variant latent --seeds 1 --first-seed "$k" \
        --transitions "$transitions" --joint-at "$joint_at" --codec "$station_codec" --clock "$clock" \
        --record "$out/fleet/record-$k" --out "$out/fleet/station-$k" --fleet "$out/fleet/station-$k.toml" \
        > "$out/fleet/station-$k.log" 2>&1 &
    pids+=($!)
    mkdir -p "$out/fleet/record-$k/rotate-seed$k"
    "$bin" dataset publish --fleet "$out/fleet/station-$k.toml" --session-dir "$out/fleet/record-$k/rotate-seed$k" \
        --every-s 30 > "$out/fleet/publish-$k.log" 2>&1 &
    publishers+=($!)
done
for p in "${pids[@]}"; do wait "$p"; done
echo "  ${SECONDS} s"
kill "${publishers[@]}" 2> /dev/null || true
for k in 0 1 2 3; do # what the last periodic publish missed
    "$bin" dataset publish --fleet "$out/fleet/station-$k.toml" --session-dir "$out/fleet/record-$k/rotate-seed$k" \
        >> "$out/fleet/publish-$k.log" 2>&1
done
"$bin" fleet status --fleet "$out/fleet/learner.toml" --json > "$out/fleet/status.json" || true

python3 - "$out" <<'PY'
import json, sys, pathlib
out = pathlib.Path(sys.argv[1])
def curves(report):
    return {r["seed"]: [(p["transitions"], p["success_rate"]) for p in r["curve"]] for r in report["runs"]}
runs = {"shared": curves(json.load(open(out / "shared/rotate_latent.json")))}
if (out / "separate/rotate_latent.json").exists():
    runs["separate"] = curves(json.load(open(out / "separate/rotate_latent.json")))
runs["fleet"] = {}
for k in range(4):
    runs["fleet"].update(curves(json.load(open(out / f"fleet/station-{k}/rotate_latent.json"))))
for seed in sorted(runs["shared"]):
    print(f"seed {seed}: " + "  ".join(f"{name} {c.get(seed)}" for name, c in runs.items()))
# The k-th evaluation of every station, at its transitions then (a real-clock episode that stalls
# on the policy runs fewer chunks, so a station can pass 500 a few transitions late).
points = min(len(c) for r in runs.values() for c in r.values())
summary = {}
for i in range(points):
    at = runs["shared"][min(runs["shared"])][i][0]
    summary[str(at)] = {
        name: {"mean": sum(c[i][1] for c in r.values()) / len(r), "stations": [r[s][i] for s in sorted(r)]}
        for name, r in runs.items()
    }
print(json.dumps(summary))
# Every training episode of every station at the dataset host, once.
dataset = {}
for k in range(4):
    report = json.load(open(out / f"fleet/station-{k}/rotate_latent.json"))
    ran = report["runs"][0]["curve"][-1]["episodes"]
    index = json.load(open(out / f"fleet/record-{k}/rotate-seed{k}/session.json"))
    stored = sorted((out / f"fleet/dataset/station-{k}").rglob("*.mcap"))
    dataset[f"station-{k}"] = {"episodes_run": ran, "recorded": len(index["episodes"]), "stored": len(stored)}
status = json.load(open(out / "fleet/status.json")) if (out / "fleet/status.json").stat().st_size else []
host = next((m for m in status if m.get("role") == "dataset"), {})
dataset["host_status"] = host.get("status", {}).get("detail")
print(json.dumps(dataset, indent=1))
json.dump({**runs, "mean_success": summary, "dataset": dataset}, open(out / "summary.json", "w"), indent=1)
PY
