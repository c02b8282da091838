#!/usr/bin/env bash
# The prepared accelerator check (issue 17): one script, at most 8 minutes on one GPU.
#
#   1. the CUDA-only tests (pytest -m gpu);
#   2. the attention benchmark on the device, float32 and bfloat16: AmpAttention's fast paths
#      against its standard variant and torch.nn.MultiheadAttention, at the paper's size and
#      the quickstart's;
#   3. 200 training steps of the paper preset under bfloat16 autocast: steps/s, peak memory.
#
# Usage, from the repository root:
#   bash benchmarks/device_check.sh            # on a machine with CUDA (the device tool's)
#   bash benchmarks/device_check.sh --smoke    # the same commands on the CPU, tiny sizes:
#                                              # what CI runs, so that the script cannot rot
set -euo pipefail
cd "$(dirname "$0")/.."

smoke=0
if [ "${1:-}" = "--smoke" ]; then smoke=1; fi
run() { echo "+ $*"; "$@"; }
python_cmd=(python)
if command -v uv >/dev/null 2>&1 && [ -f uv.lock ]; then python_cmd=(uv run --frozen python); fi

if [ "$smoke" = 1 ]; then
  device=cpu
  attention_sizes=(quickstart-inter-infer)
  reps=1
  train=(--preset tiny --steps 3 --warmup 1)
else
  device=$("${python_cmd[@]}" -c "import torch; print('cuda' if torch.cuda.is_available() else 'cpu')")
  if [ "$device" != cuda ]; then
    echo "device_check.sh: no CUDA device here; use --smoke for the CPU run" >&2
    exit 2
  fi
  attention_sizes=(paper quickstart-intra quickstart-inter quickstart-inter-infer)
  reps=20
  train=(--preset paper --steps 200)
fi

echo "== 1. CUDA-only tests"
"${python_cmd[@]}" -c "import torch; print('torch', torch.__version__, 'cuda', torch.version.cuda, 'available', torch.cuda.is_available())"
if [ "$smoke" = 1 ]; then
  run "${python_cmd[@]}" -m pytest -m gpu -q -p no:cacheprovider --co  # collected, skipped here
else
  run "${python_cmd[@]}" -m pytest -m gpu -q -p no:cacheprovider
fi

echo "== 2. attention benchmark on $device"
for dtype in float32 bfloat16; do
  run "${python_cmd[@]}" benchmarks/bench_ampattention.py --device "$device" --dtype "$dtype" \
    --sizes "${attention_sizes[@]}" --reps "$reps"
done

echo "== 3. training steps on $device, bf16 autocast"
run "${python_cmd[@]}" benchmarks/bench_train_steps.py --device "$device" --autocast bf16 "${train[@]}"
echo "== device check done"
