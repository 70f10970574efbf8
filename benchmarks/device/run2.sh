# catches: one lane per predictor; banana n = 4096, then the other objects n = 1024 with their own checkpoints.
# Every sims.catch rewrites its JSON after each chunk, so what a time box cuts off keeps its counted part.
# ROBOT: extra flags of sims.catch for every lane, e.g. ROBOT="--joint-accel 10 --control-latency 6" (the
# limited arm of docs/catching.md); TAG names the files of such a run (catch_<object>_<predictor><TAG>.json).
source benchmarks/device/setup.sh
mkdir -p $OUT/catch
T=${T:-560}
ROBOT=${ROBOT:-}
TAG=${TAG:-}
lane() {
  p=$1
  python3 -m sims.catch --object banana --predictor $p --n 4096 --chunk 1024 $ROBOT --json $OUT/catch/catch_banana_$p$TAG.json > $OUT/catch/banana_$p$TAG.log 2>&1
  for o in gourd bottle bamboo green paige; do
    O=$(python3 -c "print('$o'.capitalize())")
    ck=(); [ $p != oracle ] && [ $p != newton ] && ck=(--checkpoint checkpoints/$p/$O.npz)
    python3 -m sims.catch --object $o --predictor $p "${ck[@]}" --n 1024 --chunk 1024 $ROBOT --json $OUT/catch/catch_${o}_$p$TAG.json > $OUT/catch/${o}_$p$TAG.log 2>&1
  done
}
for p in oracle newton nae nae_df svr ekf; do
  ROBOT="$ROBOT" TAG="$TAG" timeout $T bash -c "$(declare -f lane); lane $p" &
done
wait
tail -qn 1 $OUT/catch/*.log | cut -c1-300
