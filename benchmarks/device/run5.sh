# issue #2's lead of session 28: NAE-DF trained end to end from scratch with L4 weighed 1.0 (`--w-filter 1`),
# several objects and seeds side by side on one GPU, each time-boxed by the trainer (--time-limit, a clean stop).
# RUNS: space-separated OBJECT:SEED pairs. Comes back as one tar of the runs' configs, metrics and best/last files
# compacted to float16 (the shipped format). Needs the real data in the ignored .gpu/data/origin: carry [".gpu"].
source benchmarks/device/setup.sh
export PYTHONUNBUFFERED=1
RUNS=${RUNS:-"Bamboo:0 Bamboo:1 Gourd:0 Gourd:1 Bottle:0 Green:3"}
mkdir -p /tmp/runs5
date -u
for r in $RUNS; do
  obj=${r%%:*}; seed=${r##*:}
  python3 -m jaxnae.train --data .gpu/data/origin --object $obj --model nae_df --out /tmp/runs5/wf1_${obj}_s$seed \
    --epochs ${EPOCHS:-300} --eval-every 10 --w-filter 1.0 --seed $seed --no-progress --time-limit ${T:-470} \
    > /tmp/runs5/wf1_${obj}_s$seed.log 2>&1 &
done
wait
date -u
for d in /tmp/runs5/wf1_*/; do
  for f in best last; do
    [ -f $d/$f.npz ] && python3 -c "from jaxnae import checkpoint; checkpoint.compact('$d/$f.npz', '$d/$f.f16.npz')" \
      && rm $d/$f.npz
  done
done
tar -C /tmp -cf $OUT/runs5.tar runs5
ls -la $OUT; tail -qn 1 /tmp/runs5/*/metrics.jsonl | cut -c1-300; tail -qn 3 /tmp/runs5/*.log | cut -c1-300
