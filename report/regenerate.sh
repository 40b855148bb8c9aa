#!/usr/bin/env bash
# Rewrites report/REPORT.md from the evaluations under report/runs/ (each row's results.json).
# Pass --run to evaluate the rows whose results are missing and whose weights exist
# (`vnt eval` with the row's arguments into report/runs/KEY).
# Fig. 3 (the shipped lineage's late legs) and the from-scratch curves name the checkpoints
# that `vnt train --keep-every` writes under runs/ (see README, Training).
set -euo pipefail
cd "$(dirname "$0")/.."
VNT="${VNT:-${CARGO_TARGET_DIR:-$HOME/.cache/vnt-target}/debug/vnt}"
# The first leg's budget (3,000 steps, the recipe's first `vnt train`), where most models have three seeds.
# Every table was run with the 21,250-step planner shipped in sessions 8-31 (kept in results/checkpoints):
# the report stays on it. The planner shipped since session 32 (the 3 h lineage, models/README.md) is a
# Table I and real-map row of its own.
args=(report --weights results/checkpoints/vnt-pa-cpu-21250avg.bpk --subset 300 --pixel-stride 2 --curve-limit 300 --budget 3000)
args+=(--model "VNT-PA, 10,500 steps in 2.9 h (shipped)=models/weights/vnt-pa-cpu.bpk")
for s in 18000 18500 19000 19500 20000 20500 21000; do
  args+=(--checkpoint "$s=runs/rv-d3/model-$s.bpk")
done
# The leg's last checkpoint (before averaging), kept apart from the shipped average.
args+=(--checkpoint "21250=runs/shipped-21250.bpk")
for s in 21500 22000 22500 23000 23500 24000; do
  args+=(--checkpoint "$s=runs/rv-d4/model-$s.bpk")
done
args+=(--checkpoint "24250=runs/rv-d4/model.bpk")
# From scratch, the first-leg command with --keep-every 250 (README, Training), seed 0 (and more). A kept
# checkpoint without results becomes a row (for --run) at every 500 steps only.
# VNT-PF twice: session 11's linear pose features (pf) and session 14's Fourier ones (pff,
# `--pose-encoding fourier`, the default since). Poses only (po, session 25) is VNT-PA trained with
# `--poses-only`, as the paper trains it, apart from Table I's row that zeroes the shipped model's features.
# VNT-PA (keys-only RoPE) is the paper's attention (`--config cpu-scan`: no `rope_values`), session 49-50.
for m in "VNT-PA:pa" "VNT-PA (keys-only RoPE):scan" "VNT-PA (poses only):po" "VNT-TA:ta" "VNT-PF:pf" "VNT-PF (Fourier):pff" "Causal Transformer:causal" "SRU:sru" "LSTM:lstm"; do
  label="${m%%:*}"; run="${m##*:}"
  # Other seeds (`--seed N`, runs/fs-RUN-sN) join a step's row as mean ± std.
  for seed in 0 1 2; do
    for s in 500 750 1000 1250 1500 1750 2000 2250 2500 2750 3000; do
      w="runs/fs-$run-s$seed/model-$s.bpk"
      if { [ -e "$w" ] && [ $((s % 500)) -eq 0 ]; } || [ -e "report/runs/curve-runs-fs-$run-s$seed-model-$s-first300/results.json" ]; then
        args+=(--curve "$label:$s=$w")
      fi
    done
  done
done
# The lineage's legs 2 and 3 from scratch (README, Training: --steps 6500 --lr 5e-4, then
# --steps 9000 --lr 4e-4), session 13, two data-parallel workers: VNT-PA from its own first leg
# in runs/dp-rv, VNT-TA continuing runs/fs-ta-s0; the Causal Transformer (sessions 16-18) in
# runs/fs-causal-s0 (its 9,000-step weights: results/checkpoints/fs-causal-s0-9000.bpk); VNT-PF
# (Fourier, session 19) in runs/fs-pff-s0; LSTM (from session 19) in runs/fs-lstm-s0; SRU (from
# sessions 20-22, its 9,000-step weights in results/checkpoints/fs-sru-s0-9000.bpk) in runs/fs-sru-s0; VNT-TA seed 1
# (session 24, its 9,000-step weights in results/checkpoints/fs-ta-s1-9000.bpk) in runs/fs-ta-s1; VNT-PA (poses
# only) seed 2 (session 27, its 9,000-step weights in results/checkpoints/fs-po-s2-9000.bpk) in runs/fs-po-s2.
for m in "VNT-PA:runs/dp-rv" "VNT-PA (keys-only RoPE):runs/fs-scan-s0" "VNT-PA (poses only):runs/fs-po-s2" "VNT-TA:runs/fs-ta-s0" "VNT-TA:runs/fs-ta-s1" "VNT-PF (Fourier):runs/fs-pff-s0" "VNT-PF (Fourier):runs/fs-pff-s1" "Causal Transformer:runs/fs-causal-s0" "LSTM:runs/fs-lstm-s0" "SRU:runs/fs-sru-s0"; do
  label="${m%%:*}"; dir="${m##*:}"
  # 4,000 and 5,000: points inside leg 2.
  for s in 4000 5000 6500 9000; do
    w="$dir/model-$s.bpk"
    if [ -e "$w" ] || [ -e "report/runs/curve-${dir//\//-}-model-$s-first300/results.json" ]; then
      args+=(--curve "$label:$s=$w")
    fi
  done
done
# Table I at the baselines' step budget (the recipe's three legs, 9,000 steps, no DAgger), all
# 1,000 episodes: VNT-PA's 9,000-step checkpoint (committed) and each baseline's.
args+=(--model "VNT-PA, 9,000 steps=results/checkpoints/lineage-2workers-9000.bpk")
# VNT-TA's seed-0 weights at 9,000 steps were not kept (session 14), so its real-map row could not
# be run; seed 1's (session 24) gives Table I and the real maps a VNT-TA row of its own. Poses only: seed 2,
# trained with --poses-only (session 27), beside the shipped model's features-zeroed row.
# Seeds 1 and 2 of every model join its row as mean ± std (Table I groups rows by model);
# report/train-seeds.sh trains the missing ones.
for m in "VNT-PA:pa" "VNT-PA (keys-only RoPE):scan" "VNT-PA (poses only):po" "VNT-TA:ta" "VNT-PF (Fourier):pff" "Causal Transformer:causal" "SRU:sru" "LSTM:lstm"; do
  for seed in 0 1 2; do
    label="${m%%:*}"; run="${m##*:}"
    # VNT-PA's seed 0 is the lineage's own 9,000-step checkpoint, above.
    [ "$run:$seed" = "pa:0" ] && continue
    label="$label, 9,000 steps"
    [ "$seed" != 0 ] && label="$label, seed $seed"
    key="t1-$(echo "$label" | tr 'A-Z' 'a-z' | sed 's/[^a-z0-9]/-/g')"
    # The committed 9,000-step weights (results/checkpoints) first: a fresh clone has them, not runs/.
    w="runs/fs-$run-s$seed/model-9000.bpk"
    [ -e "results/checkpoints/fs-$run-s$seed-9000.bpk" ] && w="results/checkpoints/fs-$run-s$seed-9000.bpk"
    if [ -e "$w" ] || [ -e "report/runs/$key/results.json" ]; then
      args+=(--model "$label=$w")
    fi
  done
done
exec "$VNT" "${args[@]}" "$@"
