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
. report/models.sh
# From scratch, the first-leg command with --keep-every 250 (README, Training), every seed of Table I's
# models (report/models.sh) and session 11's VNT-PF with linear pose features (pf), which has no Table I
# row. A kept checkpoint without results becomes a row (for --run) at every 500 steps only.
for m in "${table1_models[@]:0:4}" "pf|VNT-PF|" "${table1_models[@]:4}"; do
  read_model "$m"
  for seed in "${table1_seeds[@]}"; do
    for s in 500 750 1000 1250 1500 1750 2000 2250 2500 2750 3000; do
      w="runs/fs-$run-s$seed/model-$s.bpk"
      if { [ -e "$w" ] && [ $((s % 500)) -eq 0 ]; } || [ -e "report/runs/curve-runs-fs-$run-s$seed-model-$s-first300/results.json" ]; then
        args+=(--curve "$label:$s=$w")
      fi
    done
  done
done
# The recipe's legs 2 and 3 (--steps 6500 --lr 5e-4, then --steps 9000 --lr 4e-4) at 4,000, 5,000
# (inside leg 2), 6,500 and 9,000 steps, every seed in runs/fs-RUN-sSEED. VNT-PA's seed 0 is the
# lineage's legs in runs/dp-rv (session 13).
for m in "${table1_models[@]}"; do
  read_model "$m"
  for seed in "${table1_seeds[@]}"; do
    dir="runs/fs-$run-s$seed"
    is_lineage_run "$run" "$seed" && dir="runs/dp-rv"
    for s in 4000 5000 6500 9000; do
      w="$dir/model-$s.bpk"
      if [ -e "$w" ] || [ -e "report/runs/curve-${dir//\//-}-model-$s-first300/results.json" ]; then
        args+=(--curve "$label:$s=$w")
      fi
    done
  done
done
# Table I at the step budget of the recipe's three legs (9,000 steps, no DAgger), all 1,000 episodes.
# Poses only has seed 2 (session 27) beside the shipped model's features-zeroed row. Seeds 1 and 2 join
# their model's row as mean ± std (Table I groups rows by model); report/train-seeds.sh trains the missing
# ones. The committed weights (results/checkpoints) come first: a fresh clone has them, not runs/.
args+=(--model "VNT-PA, 9,000 steps=results/checkpoints/lineage-2workers-9000.bpk")
for m in "${table1_models[@]}"; do
  read_model "$m"
  for seed in "${table1_seeds[@]}"; do
    is_lineage_run "$run" "$seed" && continue
    row="$(row_name "$label" "$seed")"
    key="$(row_key "$label" "$seed")"
    w="runs/fs-$run-s$seed/model-9000.bpk"
    [ -e "results/checkpoints/fs-$run-s$seed-9000.bpk" ] && w="results/checkpoints/fs-$run-s$seed-9000.bpk"
    if [ -e "$w" ] || [ -e "report/runs/$key/results.json" ]; then
      args+=(--model "$row=$w")
    fi
  done
done
"$VNT" "${args[@]}" "$@"
# A checkpoint under runs/ without results is a row here and not in a fresh clone, whose REPORT.md
# (CI's --verify) would then differ: name them, so that such a REPORT.md is not committed.
unrun="$(grep -E '^vnt eval .* --weights runs/' report/REPORT.md | grep -Ev '  # [0-9]+ s$' || true)"
if [ -n "$unrun" ]; then
  echo "warning: report/REPORT.md lists $(echo "$unrun" | wc -l) rows whose weights only runs/ has and that have no results;" >&2
  echo "  a fresh clone regenerates it without them: run them (--run) before committing it. The first:" >&2
  echo "$unrun" | head -3 | sed 's/^/  /' >&2
fi
