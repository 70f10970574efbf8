#!/usr/bin/env bash
# Sim-pretraining of NAE-DF (issue #7): pretrain on >= 100,000 simulated throws of one object, fine-tune on 10% of
# that object's real train split, and compare on the real validation split with the models trained on real data only.
# usage: checkpoints/sim_pretrain.sh DATA SIM RUNS [OBJECT]
#   DATA: the real dataset root (.../nae_paper_dataset/origin); SIM: where the simulated throws are (made if missing)
#   RUNS: run folders and the comparison (RUNS/compare.md, RUNS/eval_<variant>/metrics.json)
# env: SIM_EPOCHS (passes of the NAE stage over the simulated train split, default 1), DF_FRACTION (share of that
#   split the NAE-DF stage sees, default 1), TIME_LIMIT (seconds per training stage, default none), SIM_CHUNK (worlds
#   per compiled simulation batch, default 512; 4096 on a GPU).
# Every stage resumes from its last.npz and is skipped once finished, so the script can be called again after a stop.
set -eu
data=$1 sim=$2 runs=$3 obj=${4:-Banana}
lower=$(echo "$obj" | tr '[:upper:]' '[:lower:]')
sim_epochs=${SIM_EPOCHS:-1} df_fraction=${DF_FRACTION:-1} limit=${TIME_LIMIT:-0}
export XLA_PYTHON_CLIENT_PREALLOCATE=false
mkdir -p "$runs"

# 100,000 throws (seed 0) and 600 more (seed 1): 100,097 train after the 0.5% validation split below
for spec in "100000 0" "600 1"; do
  set -- $spec
  [ -f "$sim/trimmed_${obj}_$1/_sim.json" ] || python3 -m sims.throws --object "$lower" --n "$1" --seed "$2" --out "$sim" \
    --chunk "${SIM_CHUNK:-512}"
done

finished() {  # finished NAME EPOCHS: the stage's last.npz has reached EPOCHS
  [ -f "$runs/$1/last.npz" ] && python3 -c "import sys; from jaxnae import checkpoint
sys.exit(checkpoint.read_meta('$runs/$1/last.npz')['epoch'] < $2)"
}
train() {  # train NAME EPOCHS [flags...]: one stage, resumed, skipped when finished; stops the script if cut short
  name=$1 epochs=$2
  shift 2
  finished "$name" "$epochs" && return
  python3 -m jaxnae.train --object "$obj" --out "$runs/$name" --epochs "$epochs" --resume --no-progress \
    --time-limit "$limit" "$@" > "$runs/$name.log" 2>&1
  finished "$name" "$epochs" || { echo "$name stopped before epoch $epochs (see $runs/$name.log); call again"; exit 3; }
}
simflags=(--data "$sim" --val-fraction 0.005 --warmup-epochs 0 --eval-every 1)
ftflags=(--data "$data" --train-fraction 0.1 --lr 3e-4 --warmup-epochs 2 --eval-every 5)
# pretraining on simulated throws: NAE from scratch, then NAE-DF from it
train sim_nae "$sim_epochs" --model nae "${simflags[@]}"
train sim_nae_df 1 --model nae_df --init-from "$runs/sim_nae/best.npz" --train-fraction "$df_fraction" \
  --w-filter 0.05 --lr 3e-4 "${simflags[@]}"
# fine-tuning on 10% of the real train split (one minibatch per epoch)
train ft_nae_df 100 --model nae_df --init-from "$runs/sim_nae_df/best.npz" --w-filter 0.05 "${ftflags[@]}"
# the same 10% without pretraining: NAE from scratch, then NAE-DF from it
train real10_nae 400 --model nae --data "$data" --train-fraction 0.1 --eval-every 20
train real10_nae_df 100 --model nae_df --init-from "$runs/real10_nae/best.npz" --w-filter 0.05 "${ftflags[@]}"
# last, the longest stage: the candidate to ship (#7: if it beats the shipped file), the pretrained NAE-DF
# fine-tuned on all of the train split
train ft100_nae_df 40 --model nae_df --init-from "$runs/sim_nae_df/best.npz" --w-filter 0.05 "${ftflags[@]}" \
  --train-fraction 1  # (the last value of a repeated flag wins)

# every variant through the evaluation on the real validation split; shipped = trained on all of the train split
variants="sim_only sim_then_real10 real10 sim_then_real100 real100_shipped"
declare -A ckpt=([sim_only]="$runs/sim_nae_df/best.npz" [sim_then_real10]="$runs/ft_nae_df/best.npz"
                 [real10]="$runs/real10_nae_df/best.npz" [sim_then_real100]="$runs/ft100_nae_df/best.npz"
                 [real100_shipped]="checkpoints/nae_df/$obj.npz")
for v in $variants; do
  [ -f "$runs/eval_$v/metrics.json" ] && [ "$runs/eval_$v/metrics.json" -nt "${ckpt[$v]}" ] && continue
  mkdir -p "$runs/ckpt_$v/nae_df"
  cp "${ckpt[$v]}" "$runs/ckpt_$v/nae_df/$obj.npz"
  python3 -m jaxnae.evaluate --data "$data" --out "$runs/eval_$v" --checkpoints "$runs/ckpt_$v" --methods nae_df \
    --objects "$obj" --split val --no-generalization --no-progress > "$runs/eval_$v.log" 2>&1
done
python3 - "$runs" "$obj" $variants <<'EOF'
import json, sys
runs, obj, *variants = sys.argv[1:]
rows = ["| NAE-DF variant | first hit (s) | stay (s) | goal error 0.1 / 0.2 / 0.3 s ahead (cm) | n |",
        "|---|---|---|---|---|"]
for v in variants:
    m = json.load(open(f"{runs}/eval_{v}/metrics.json"))
    hit, stay = m["leading_time_s"][obj]["nae_df"], m["leading_time_stay_s"][obj]["nae_df"]
    err = " / ".join(f"{100 * m['goal_error_m'][lead][obj]['nae_df']['mean']:.2f}" for lead in ("0.1", "0.2", "0.3"))
    rows.append(f"| {v} | {hit['mean']:.3f} ± {hit['std']:.3f} | {stay['mean']:.3f} ± {stay['std']:.3f} | {err} "
                f"| {hit['n']} |")
open(f"{runs}/compare.md", "w").write("\n".join(rows) + "\n")
print("\n".join(rows))
EOF
