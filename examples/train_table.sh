#!/usr/bin/env bash
# Train the shipped model's recipe, its ablations and the peer, each at the shipped model's
# budget, and score every one on people it never trained on (realistic sensors).
#
#   bash examples/train_table.sh OUT [SEEDS] [EPOCHS]
#
# OUT gets dataset/ (unless DATA= points at one), one checkpoint per row, seed and stage
# (ROW-sSEED[-STAGE].pt with its .metrics.jsonl / .png; ROW-sSEED*.done once a stage ends),
# eval-ROW-sSEED-{test-n1,test-n4,val-n1}.json and summary.json (mean and spread over seeds).
# Every row gets the whole recipe: stage 1 (EPOCHS epochs, 2.5 as shipped), then the same
# one-epoch fine-tunes the default went through (FINETUNES, model card "Training"), each from
# the previous stage's weights; the last stage is the row's checkpoint.
# Resumable at every level: run the same command again after an interruption (a finished
# stage is skipped, a cut one resumes from its last 100-step checkpoint).
# Environment:
#   ROWS     default "none no-shape mlp-ik no-shared-integral no-skeleton-supervision transpose"
#   DEVICE   cuda when one is visible, else cpu; GPUS (default: all visible) processes under torchrun
#   SHARD    k/n: this process takes every n-th (row, seed) pair from the k-th (0-based), so on a
#            CPU `SHARD=0/2 ... & SHARD=1/2 ...` keeps two cores busy with one thread each
#   THREADS  torch threads per process (default 1 on cpu); MOCAP (default ../shared/mocap)
#   TEST     the unseen set's evaluate options (default: the card's unseen CMU performers)
#   FINETUNE how many of the fine-tunes to run (default all; 0 stops after stage 1)
#   PARALLEL n: run the n shards at once, each in its own process (logs: OUT/shard-k.log), then
#            summarise; on one GPU the small LSTM jobs leave it mostly idle, so n of them share
#            it at nearly full speed each (with several GPUs, shard k runs on GPU k mod count)
set -euo pipefail
OUT=${1:?usage: train_table.sh OUT [SEEDS] [EPOCHS]}
SEEDS=${2:-"0 1"}
EPOCHS=${3:-2.5}
ROWS=${ROWS:-"none no-shape mlp-ik no-shared-integral no-skeleton-supervision transpose"}
MOCAP=${MOCAP:-../shared/mocap}
SHARD=${SHARD:-0/1}
DEVICE=${DEVICE:-$(python3 -c "import torch; print('cuda' if torch.cuda.is_available() else 'cpu')")}
W1200="--speed-range 0.8 1.25 --window 1200 --batch 6"
CMU8="$W1200 --family-weights cmu=0.8,bandai=0.1,reactidle=0.1"
FINETUNES=(   # name, then its options (with --epochs 1 --init <the previous stage>)
    "speed --lr 3e-4 --speed-range 0.8 1.25"
    "w1200 --lr 3e-4 $W1200"
    "cmu8 --lr 3e-4 $CMU8"
    "cmu8b --lr 2e-4 $CMU8"
    "cmu8c --lr 1.5e-4 $CMU8"
    "cmu8d --lr 1e-4 $CMU8"
    "cmu8e --lr 7e-5 $CMU8"
    "cmu9 --lr 5e-5 $W1200 --family-weights cmu=0.9,bandai=0.05,reactidle=0.05"
)
FINETUNE=${FINETUNE:-${#FINETUNES[@]}}
TEST=${TEST:-"--source $MOCAP/cmu-asfamc.tar.xz $MOCAP/cmu-bvh.tar.xz $MOCAP/cmu-dance.tar.xz --performers test"}
mkdir -p "$OUT"
DATA=${DATA:-$OUT/dataset}
# bfloat16 autocast on CUDA and on CPUs with AMX (same accuracy, 2.3x faster: model card)
AMP=$(python3 -c "import torch; print('--amp' if '$DEVICE' == 'cuda' or
    getattr(torch.cpu, '_is_amx_tile_supported', lambda: False)() else '')")
if [ "$DEVICE" = cuda ]; then
    GPUS=${GPUS:-$(python3 -c "import torch; print(max(1, torch.cuda.device_count()))")}
    THREADS=${THREADS:-0}
else
    GPUS=1
    THREADS=${THREADS:-1}
fi
# scored on ONNX Runtime in float (equal to the eager reference to the second decimal, faster)
RUNNER=$(python3 -c "import importlib.util as u; print('onnx' if u.find_spec('onnxruntime') else 'eager')")
train() {   # fip-bridge train ARGS..., under torchrun when there are several GPUs
    if [ "$GPUS" -gt 1 ]; then
        torchrun --standalone --nproc_per_node "$GPUS" -m fip_bridge.cli train "$@"
    else
        fip-bridge train "$@"
    fi
}

if [ ! -f "$DATA/manifest.json" ]; then
    fip-bridge dataset build --out "$DATA" --source "$MOCAP"/*.tar.xz --mirror \
        --acc-smoothing 1 2 4 --bodies 1 --workers "$(nproc)" --quiet
fi

if [ "${PARALLEL:-1}" -gt 1 ]; then   # the shards at once, then the summary below
    ngpu=$([ "$DEVICE" = cuda ] && echo "$GPUS" || echo 0)   # GPUS: counted above, or the caller's
    pids=()
    for k in $(seq 0 $((PARALLEL - 1))); do
        gpu=(); [ "$ngpu" -gt 0 ] && gpu=(CUDA_VISIBLE_DEVICES=$((k % ngpu)) GPUS=1)
        env "${gpu[@]}" PARALLEL=1 SHARD="$k/$PARALLEL" DATA="$DATA" bash "$0" "$OUT" "$SEEDS" "$EPOCHS" \
            > "$OUT/shard-$k.log" 2>&1 &
        pids+=($!)
    done
    failed=0
    for k in "${!pids[@]}"; do
        wait "${pids[$k]}" && continue
        failed=1
        echo "shard $k/$PARALLEL failed: $OUT/shard-$k.log" >&2
        tail -5 "$OUT/shard-$k.log" >&2
    done
    [ "$failed" -eq 0 ] || exit 1
    ROWS=""   # every pair is done: skip to the summary
fi

i=0
for row in $ROWS; do      # row by row, so a row's seeds are done before the next row starts
    for seed in $SEEDS; do
        i=$((i + 1))
        [ $(((i - 1) % ${SHARD#*/})) -eq "${SHARD%/*}" ] || continue
        arch=fip; ablation=$row
        if [ "$row" = transpose ]; then arch=transpose; ablation=none; fi
        common=(--data "$DATA" --arch "$arch" --ablation "$ablation" --seed "$seed"
                --device "$DEVICE" --threads "$THREADS" --quiet $AMP)
        ck="$OUT/$row-s$seed.pt"
        if [ ! -f "${ck%.pt}.done" ]; then
            resume=(); [ -f "${ck%.pt}.train.pt" ] && resume=(--resume)
            train "${common[@]}" --out "$ck" --epochs "$EPOCHS" "${resume[@]}"
            touch "${ck%.pt}.done"
        fi
        for stage in "${FINETUNES[@]:0:$FINETUNE}"; do
            name=${stage%% *}; opts=${stage#* }
            next="$OUT/$row-s$seed-$name.pt"
            if [ ! -f "${next%.pt}.done" ]; then
                resume=(); [ -f "${next%.pt}.train.pt" ] && resume=(--resume)
                # shellcheck disable=SC2086  # opts is a list of options
                train "${common[@]}" --out "$next" --epochs 1 --init "$ck" $opts "${resume[@]}"
                touch "${next%.pt}.done"
            fi
            ck=$next
        done
        # the card's two tables: unseen CMU performers (realistic and smoothed sensors) and
        # the val split (its unseen-people groups are the selection rule)
        ev=(fip-bridge evaluate --checkpoint "$ck" --runner "$RUNNER"
            --threads "$((THREADS > 0 ? THREADS : 1))" --json --quiet)
        tag="$OUT/eval-$row-s$seed"
        for n in 1 4; do
            # shellcheck disable=SC2086  # TEST is a list of options
            [ -f "$tag-test-n$n.json" ] || { "${ev[@]}" --acc-smoothing "$n" $TEST > "$tag.tmp" &&
                                              mv "$tag.tmp" "$tag-test-n$n.json"; }
        done
        [ -f "$tag-val-n1.json" ] || { "${ev[@]}" --acc-smoothing 1 --data "$DATA" --split val > "$tag.tmp" &&
                                        mv "$tag.tmp" "$tag-val-n1.json"; }
    done
done

python3 - "$OUT" <<'PY'
import glob, json, os, statistics, sys
out = sys.argv[1]
rows = {}
for f in sorted(glob.glob(os.path.join(out, "eval-*.json"))):
    row, seed, split, n = os.path.basename(f)[5:-5].rsplit("-", 3)
    r = json.load(open(f))
    m = {k: r[k] for k in ("SIP", "Ang", "Pos", "Jitter")}
    groups = [r["per_corpus"].get(c, {}).get("SIP") for c in ("cmu-bvh", "reactidle")]
    if split == "val" and None not in groups:   # the selection rule: mean SIP of the val's
        m = {"rule": sum(groups) / 2, **m}          # unseen-people groups (model card)
    rows.setdefault(f"{row} {split}-{n}", []).append(m)
summary = {k: {m: (round(statistics.mean(v[m] for v in runs), 3),
                   round(statistics.pstdev(v[m] for v in runs), 3), len(runs)) for m in runs[0]}
           for k, runs in rows.items()}
json.dump(summary, open(os.path.join(out, "summary.json"), "w"), indent=2)
for k, v in summary.items():
    print(f"{k:36s}", "  ".join(f"{m} {a:.2f}±{s:.2f}" for m, (a, s, _) in v.items()),
          f"({next(iter(v.values()))[2]} seeds)")
PY
