# needs, in the ignored .gpu/: data/origin (the real data), diag/<run>/{config.json,last.f16.npz} (the GPU runs'
# saved states) and old/jaxnae (git archive ea81d60 jaxnae: the code before the precision pin); carry [".gpu"]
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
CHECK=benchmarks/results/session29_wf1/nan_gradient_check.py
nvidia-smi --query-gpu=name --format=csv
for r in Bottle_s0 Bamboo_s1; do
  echo "== old code (HEAD before the fix): $r"; PYTHONPATH=.gpu/old timeout 70 python3 $CHECK .gpu/diag/$r 2>&1 | grep -v Warn
  echo "== this tree (full precision): $r"; PYTHONPATH=$PWD timeout 70 python3 $CHECK .gpu/diag/$r 2>&1 | grep -v Warn
done
