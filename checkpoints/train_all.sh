#!/usr/bin/env bash
# Train NAE (or NAE-DF) for several objects in parallel, one process per (object, model).
# usage: checkpoints/train_all.sh DATA RUNS MODEL "OBJECTS" [extra train flags...]
#   MODEL nae:    trains from scratch into RUNS/nae_<Object>
#   MODEL nae_df: starts from RUNS/nae_<Object>/best.npz into RUNS/nae_df_<Object>
#   MODEL nae_orientation: NAE with --orientation-input, from scratch into RUNS/nae_orientation_<Object>
# Every run resumes when its last.npz exists, so the script can be called again after a --time-limit stop.
set -u
data=$1 runs=$2 model=$3 objects=$4
shift 4
export XLA_PYTHON_CLIENT_PREALLOCATE=false
mkdir -p "$runs"
for obj in $objects; do
  out="$runs/${model}_${obj}"
  extra=() trained=$model
  [ "$model" = nae_df ] && extra=(--init-from "$runs/nae_${obj}/best.npz")
  [ "$model" = nae_orientation ] && extra=(--orientation-input) trained=nae
  python -m jaxnae.train --data "$data" --object "$obj" --model "$trained" --out "$out" --resume --no-progress \
    "${extra[@]}" "$@" > "$runs/${model}_${obj}.log" 2>&1 &
done
wait
