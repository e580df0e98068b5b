#!/usr/bin/env bash
# The codec's training step against PyTorch in one sitting: every (path, batch) in its own process,
# so each peak memory (VmHWM / max RSS) is that configuration's alone. Paper-size hand, 2 threads.
#
#   bash bench/codec_train_vs_pytorch.sh [PYTHON]     # PYTHON: an interpreter with torch
#
# Prints one line per configuration: median step time and peak memory.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${1:-python3}
threads=${THREADS:-2}
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/dexloop-target}"
export RAYON_NUM_THREADS=$threads CODEC_BENCH_LATENCY=0
cargo bench --bench codec --no-run -q 2>/dev/null || cargo bench --bench codec --no-run
for round in 1 2; do
    for b in 256 4096; do
        for engine in cpu burn; do
            out=$(CODEC_BENCH_ENGINE=$engine CODEC_BENCH_BATCHES=$b cargo bench -q --bench codec 2>/dev/null)
            step=$(grep -o 'median [0-9.]* ms' <<<"$out" | head -1)
            peak=$(grep -o 'VmHWM): [0-9]* MiB' <<<"$out" | grep -o '[0-9]* MiB')
            echo "round $round  b$b  dexloop $engine: $step, peak $peak"
        done
        PY_JSON=$("$python" bench/pytorch_codec.py bench --threads "$threads" --train-batches "$b" --json) \
            "$python" -c '
import json, os, sys
r = json.loads(os.environ["PY_JSON"])
b, rnd = sys.argv[1], sys.argv[2]
step, torch, peak = r["train_step_b" + b]["median_ms"], r["torch"], r["peak_rss_mib"]
print(f"round {rnd}  b{b}  pytorch {torch}: median {step:.1f} ms, peak {peak:.0f} MiB")
' "$b" "$round"
    done
done
