export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name --format=csv
for r in Bottle_s0 Bamboo_s1; do
  echo "== old code (HEAD before the fix): $r"; PYTHONPATH=.gpu/old timeout 70 python3 .gpu/diag/check.py .gpu/diag/$r 2>&1 | grep -v Warn
  echo "== this tree (full precision): $r"; PYTHONPATH=$PWD timeout 70 python3 .gpu/diag/check.py .gpu/diag/$r 2>&1 | grep -v Warn
done
