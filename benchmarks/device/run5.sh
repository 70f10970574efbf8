# issue #2: NAE-DF from scratch with L4 weighed 1.0 (`--w-filter 1`), beside NAE from scratch with the same seed
# (the configs then differ in the model alone: same initial NAE weights, same minibatches), several runs side by
# side on one GPU, each time-boxed by the trainer (--time-limit, a clean stop).
# RUNS: space-separated [MODEL:]OBJECT:SEED[:EPOCHS[:W]] (MODEL nae_df, the default, or nae; EPOCHS 300 by default;
# W: the run's --start-window, the trainer's default if not given, else named in the run's folder as _wW).
# Needs the real data in the ignored .gpu/data/origin: carry [".gpu"]. A run whose folder the previous call sent
# back (unpacked into .gpu/runs5/) is resumed. Comes back as runs5_<k>.tar, two runs each: config, metrics, log,
# last.npz whole (to resume), best.npz compacted to float16 (the shipped format) as best.f16.npz.
source benchmarks/device/setup.sh
export PYTHONUNBUFFERED=1
RUNS=${RUNS:-"Bamboo:0 Bamboo:1 Gourd:0 Gourd:1 Bottle:0 Green:3"}
R=/tmp/runs5
mkdir -p $R
[ -d .gpu/runs5 ] && cp -r .gpu/runs5/. $R/
date -u
names=""
for r in $RUNS; do
  IFS=: read -r a b c d e <<< "$r"
  case $a in nae|nae_df) model=$a; obj=$b; seed=$c; epochs=${d:-300}; w=$e;; *) model=nae_df; obj=$a; seed=$b; epochs=${c:-300}; w=$d;; esac
  if [ $model = nae_df ]; then name=wf1_${obj}_s$seed; extra="--w-filter 1.0"; else name=nae_${obj}_s$seed; extra=""; fi
  [ -n "$w" ] && name=${name}_w$w && extra="$extra --start-window $w"
  resume=""; [ -f $R/$name/last.npz ] && resume="--resume"
  names="$names $name"
  python3 -m jaxnae.train --data .gpu/data/origin --object $obj --model $model --out $R/$name $extra $resume \
    --epochs $epochs --eval-every 10 --seed $seed --no-progress --time-limit ${T:-470} >> $R/$name.log 2>&1 &
done
wait
date -u
k=0; group=""
for name in $names; do
  d=$R/$name
  if [ -f $d/best.npz ]; then
    python3 -c "from jaxnae import checkpoint; checkpoint.compact('$d/best.npz', '$d/best.f16.npz')" && rm $d/best.npz
  fi
  group="$group $name $name.log"
  if [ $(echo $group | wc -w) -ge 4 ]; then k=$((k + 1)); tar -C $R -cf $OUT/runs5_$k.tar $group; group=""; fi
done
[ -n "$group" ] && tar -C $R -cf $OUT/runs5_$((k + 1)).tar $group
ls -la $OUT
for name in $names; do echo "$name: $(tail -n 1 $R/$name/metrics.jsonl | cut -c1-200)"; tail -n 2 $R/$name.log | cut -c1-300; done
