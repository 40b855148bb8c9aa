# Table I's from-scratch models, sourced by report/train-seeds.sh (what it trains) and
# report/regenerate.sh (what it evaluates), so the two cannot name different models or seeds.
# Each entry: RUN|LABEL|the `vnt train` flags that set the model apart from VNT-PA (cpu-rv).
# RUN names runs/fs-RUN-sSEED and results/checkpoints/fs-RUN-sSEED-9000.bpk. VNT-TA keeps the linear
# pose features of its first two seeds (sessions 10 and 24).
# shellcheck disable=SC2034 # used by the scripts that source this file
table1_models=(
  "pa|VNT-PA|"
  "scan|VNT-PA (keys-only RoPE)|--config cpu-scan"
  "po|VNT-PA (poses only)|--poses-only"
  "ta|VNT-TA|--positional temporal --pose-encoding linear"
  "pff|VNT-PF (Fourier)|--positional feature"
  "causal|Causal Transformer|--arch causal"
  "sru|SRU|--arch sru"
  "lstm|LSTM|--arch lstm"
)
# shellcheck disable=SC2034
table1_seeds=(0 1 2)
# VNT-PA's seed 0 is the lineage's own run (runs/dp-rv; results/checkpoints/lineage-2workers-9000.bpk).
is_lineage_run() { [ "$1:$2" = "pa:0" ]; }
# Sets run, label and flags from one table1_models entry.
read_model() { IFS='|' read -r run label flags <<< "$1"; }
# The name of a model's Table I row at the 9,000-step budget (LABEL SEED), and its report/runs key.
row_name() {
  if [ "$2" = 0 ]; then echo "$1, 9,000 steps"; else echo "$1, 9,000 steps, seed $2"; fi
}
row_key() { echo "t1-$(row_name "$1" "$2" | tr 'A-Z' 'a-z' | sed 's/[^a-z0-9]/-/g')"; }
# The evaluations under report/runs that name runs/fs-RUN-sSEED or its Table I row (RUN LABEL SEED):
# an earlier run of the same directory left them where a new run's checkpoints will be evaluated.
results_of_run() {
  local key d
  key="$(row_key "$2" "$3")"
  for d in report/runs/curve-runs-fs-"$1"-s"$3"-model-* report/runs/curve-alone-runs-fs-"$1"-s"$3"-model-* \
    report/runs/{,alone-,test-,test-alone-}"$key" report/runs/maps-"${key#t1-}"; do
    [ -e "$d/results.json" ] && echo "$d"
  done
  return 0
}
