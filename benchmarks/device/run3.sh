# catches of the other five objects (n = 1024): oracle + newton in one process, nae and nae_df (own checkpoints)
source benchmarks/device/setup.sh
mkdir -p $OUT/catch
T=${T:-430}
for o in bamboo bottle gourd green paige; do
  O=$(python3 -c "print('$o'.capitalize())")
  timeout $T python3 -m sims.catch --object $o --predictor oracle newton --n 1024 --chunk 512 --json $OUT/catch/catch_${o}_base.json > $OUT/catch/${o}_base.log 2>&1 &
  for p in nae nae_df; do
    timeout $T python3 -m sims.catch --object $o --predictor $p --checkpoint checkpoints/$p/$O.npz --n 1024 --chunk 512 --json $OUT/catch/catch_${o}_$p.json > $OUT/catch/${o}_$p.log 2>&1 &
  done
done
wait
tail -n 2 $OUT/catch/*.log
