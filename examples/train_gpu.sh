#!/usr/bin/env bash
# Train the shipped model's recipe, its ablations and the peer on a CUDA machine, and score
# every checkpoint on the honest test (performers never trained on, realistic sensors).
#
#   bash examples/train_gpu.sh OUT [SEEDS] [EPOCHS]
#
# OUT gets dataset/ (unless DATA= points at one), one checkpoint per row and seed
# (ROW-sSEED.pt with its .metrics.jsonl / .png), eval-ROW-sSEED.json, and summary.json
# (mean and spread over seeds per row). Runs one process per GPU under torchrun.
# Everything is resumable: run the same command again after an interruption.
# Every row gets the shipped model's whole recipe: stage 1 (EPOCHS epochs), then the same
# one-epoch fine-tunes the default went through (FINETUNES below, model card "Training"),
# each starting from the previous stage's weights; the last stage is the row's checkpoint.
# Environment: DEVICE (default cuda), ROWS (default "none no-shape mlp-ik no-shared-integral
# no-skeleton-supervision add-shape transpose"), GPUS (default: all visible), MOCAP (default ../shared/mocap),
# FINETUNE=0 to stop after stage 1.
set -euo pipefail
OUT=${1:?usage: train_gpu.sh OUT [SEEDS] [EPOCHS]}
SEEDS=${2:-"0 1"}
EPOCHS=${3:-12}
DEVICE=${DEVICE:-cuda}
ROWS=${ROWS:-"none no-shape mlp-ik no-shared-integral no-skeleton-supervision add-shape transpose"}
MOCAP=${MOCAP:-../shared/mocap}
FINETUNE=${FINETUNE:-1}
W1200="--speed-range 0.8 1.25 --window 1200 --batch 6"
FINETUNES=(   # name, then its options (with --epochs 1 --init <the previous stage>)
    "speed --lr 3e-4 --speed-range 0.8 1.25"
    "w1200 --lr 3e-4 $W1200"
    "cmu8 --lr 3e-4 $W1200 --family-weights cmu=0.8,bandai=0.1,reactidle=0.1"
    "cmu8b --lr 2e-4 $W1200 --family-weights cmu=0.8,bandai=0.1,reactidle=0.1"
    "cmu8c --lr 1.5e-4 $W1200 --family-weights cmu=0.8,bandai=0.1,reactidle=0.1"
    "cmu8d --lr 1e-4 $W1200 --family-weights cmu=0.8,bandai=0.1,reactidle=0.1"
    "cmu8e --lr 7e-5 $W1200 --family-weights cmu=0.8,bandai=0.1,reactidle=0.1"
    "cmu9 --lr 5e-5 $W1200 --family-weights cmu=0.9,bandai=0.05,reactidle=0.05"
)
mkdir -p "$OUT"
DATA=${DATA:-$OUT/dataset}
if [ "$DEVICE" = cuda ]; then
    GPUS=${GPUS:-$(python3 -c "import torch; print(max(1, torch.cuda.device_count()))")}
    AMP=--amp
else
    GPUS=${GPUS:-1}
    AMP=
fi

if [ ! -f "$DATA/manifest.json" ]; then
    fip-bridge dataset build --out "$DATA" --source "$MOCAP"/*.tar.xz --mirror \
        --acc-smoothing 1 2 4 --bodies 1 --workers "$(nproc)" --quiet
fi

for row in $ROWS; do
    for seed in $SEEDS; do
        ck="$OUT/$row-s$seed.pt"
        arch=fip; ablation=$row
        if [ "$row" = transpose ]; then arch=transpose; ablation=none; fi
        resume=; [ -f "${ck%.pt}.train.pt" ] && resume=--resume
        torchrun --standalone --nproc_per_node "$GPUS" -m fip_bridge.cli train --data "$DATA" \
            --out "$ck" --arch "$arch" --ablation "$ablation" --seed "$seed" \
            --epochs "$EPOCHS" --device "$DEVICE" $AMP $resume --quiet
        if [ "$FINETUNE" = 1 ]; then
            for stage in "${FINETUNES[@]}"; do
                name=${stage%% *}; opts=${stage#* }
                next="$OUT/$row-s$seed-$name.pt"
                resume=; [ -f "${next%.pt}.train.pt" ] && resume=--resume
                # shellcheck disable=SC2086  # opts is a list of options
                torchrun --standalone --nproc_per_node "$GPUS" -m fip_bridge.cli train --data "$DATA" \
                    --out "$next" --arch "$arch" --ablation "$ablation" --seed "$seed" --epochs 1 \
                    --init "$ck" $opts --device "$DEVICE" $AMP $resume --quiet
                ck=$next
            done
        fi
        for n in 1 4; do   # realistic (instantaneous) and smoothed sensors
            fip-bridge evaluate --checkpoint "$ck" --data "$DATA" --split test \
                --acc-smoothing "$n" --json --quiet > "$OUT/eval-$row-s$seed-n$n.json"
        done
    done
done

python3 - "$OUT" <<'EOF'
import glob, json, os, statistics, sys
out = sys.argv[1]
rows = {}
for f in sorted(glob.glob(os.path.join(out, "eval-*.json"))):
    row, seed, n = os.path.basename(f)[5:-5].rsplit("-", 2)
    r = json.load(open(f))
    rows.setdefault(f"{row} {n}", []).append({k: r[k] for k in ("SIP", "Ang", "Pos", "Jitter")})
summary = {k: {m: (round(statistics.mean(v[m] for v in runs), 3),
                   round(statistics.pstdev(v[m] for v in runs), 3)) for m in runs[0]}
           for k, runs in rows.items()}
json.dump(summary, open(os.path.join(out, "summary.json"), "w"), indent=2)
for k, v in summary.items():
    print(f"{k:28s}", "  ".join(f"{m} {a:.2f}±{s:.2f}" for m, (a, s) in v.items()))
EOF
