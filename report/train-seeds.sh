#!/usr/bin/env bash
# Trains Table I's from-scratch rows: the recipe's three legs (README, "Commands of the older lineage";
# models/README.md) for every model and seed whose 9,000-step weights are not yet in results/checkpoints.
# Each run is resumable (runs/fs-RUN-sSEED): run the script again and it goes on where it stopped.
# When a run reaches 9,000 steps its weights, state and log are copied to results/checkpoints and
# results/, where report/regenerate.sh finds them (`--run` then evaluates the new rows).
#
#   report/train-seeds.sh --list                  what is missing, and the commands, without running them
#   report/train-seeds.sh [RUN:SEED ...]          train those (default: every missing one, in table order)
#   TRAIN_FLAGS="--backend cuda" report/train-seeds.sh ...   extra `vnt train` flags (same batches, any backend)
#
# A run takes 1.3-3.3 h on this 2-core machine (0.5-1.3 s a step with two workers; models/README.md).
set -euo pipefail
cd "$(dirname "$0")/.."
VNT="${VNT:-${CARGO_TARGET_DIR:-$HOME/.cache/vnt-target}/debug/vnt}"

. report/models.sh
# The legs: steps and peak learning rate.
legs=("3000 8e-4" "6500 5e-4" "9000 4e-4")

model_field() { # RUN label|flags: one field of that run's table1_models entry
  local m run label flags
  for m in "${table1_models[@]}"; do
    read_model "$m"
    [ "$run" = "$1" ] && { echo "${!2}"; return 0; }
  done
  echo "train-seeds.sh: unknown run '$1' (one of: ${table1_models[*]%%|*})" >&2
  return 1
}

done_already() { # RUN SEED
  is_lineage_run "$1" "$2" && return 0
  [ -e "results/checkpoints/fs-$1-s$2-9000.bpk" ]
}

step_of() { # the step a run directory's state.json is at (0 without one)
  local st="$1/state.json"
  [ -e "$st" ] || { echo 0; return; }
  sed -n 's/^{"step":\([0-9]*\),.*/\1/p' "$st"
}

list=0
todo=()
for a in "$@"; do
  case "$a" in
    --list) list=1 ;;
    *:*) model_field "${a%%:*}" flags >/dev/null; todo+=("$a") ;;
    *) echo "train-seeds.sh: expected --list or RUN:SEED, got '$a'" >&2; exit 2 ;;
  esac
done
if [ ${#todo[@]} -eq 0 ]; then
  for seed in "${table1_seeds[@]}"; do
    for m in "${table1_models[@]}"; do
      read_model "$m"
      done_already "$run" "$seed" || todo+=("$run:$seed")
    done
  done
fi

for item in "${todo[@]}"; do
  run="${item%%:*}"; seed="${item#*:}"
  if done_already "$run" "$seed"; then
    echo "$run seed $seed: done (results/checkpoints)"; continue
  fi
  out="runs/fs-$run-s$seed"
  # shellcheck disable=SC2206 # the model's flags and TRAIN_FLAGS are word lists
  extra=($(model_field "$run" flags) ${TRAIN_FLAGS:-})
  config=(--config cpu-rv)
  [[ " ${extra[*]} " == *" --config "* ]] && config=()
  common=("${config[@]}" --queries 96 --aux-weight 2 --samples data/cache/samples-train-ps.json --seed "$seed" \
    --workers 2 --keep-every 500 --out "$out" "${extra[@]}")
  step=$(step_of "$out")
  echo "$run seed $seed: at step $step ($out)"
  # A run from step 0 replaces any earlier run of this directory: that run's evaluations (git keeps
  # them) would otherwise stand for this run's checkpoints in REPORT.md.
  if [ "$step" = 0 ]; then
    label="$(model_field "$run" label)"
    mapfile -t stale < <(results_of_run "$run" "$label" "$seed")
    if [ ${#stale[@]} -gt 0 ]; then
      echo "  ${#stale[@]} evaluations of an earlier $out are under report/runs (${stale[0]}, ...): $( [ $list = 1 ] && echo "starting removes them" || echo "removed")"
      [ $list = 1 ] || rm -r "${stale[@]}"
    fi
  fi
  for leg in "${legs[@]}"; do
    steps="${leg% *}"; lr="${leg#* }"
    [ "$step" -ge "$steps" ] && continue
    echo "  $VNT train ${common[*]} --steps $steps --lr $lr"
    [ $list = 1 ] && continue
    "$VNT" train "${common[@]}" --steps "$steps" --lr "$lr"
    step=$(step_of "$out")
  done
  [ $list = 1 ] && continue
  cp "$out/model-9000.bpk" "results/checkpoints/fs-$run-s$seed-9000.bpk"
  cp "$out/state.json" "results/checkpoints/fs-$run-s$seed-9000.json"
  cp "$out/metrics.csv" "results/from-scratch-$run-s$seed-train-9000.csv"
  echo "$run seed $seed: 9,000 steps, $(sed -n 's/.*"elapsed_s":\([0-9.]*\).*/\1/p' "$out/state.json") s of training"
done
