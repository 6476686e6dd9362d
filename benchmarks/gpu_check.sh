#!/usr/bin/env bash
# GPU readiness check for the rasterizer, in at most ~8 minutes on one GPU, offline.
#
# Runs, each under its own time limit:
#   1. a fresh virtual environment from local wheels only (no network at run time),
#   2. the fast rasterizer tests (pytest -m 'not slow' tests/rasterizer_test.py),
#   3. the rasterizer benchmark (10k_256, rgbd_320x576, rgbd_680x1200),
#   4. one merge of the `:paper` pipeline (576x320, 100 Adam iterations, angle 10),
# and writes $OUT/gpu_check.json (one record per step: status, seconds, exit code,
# log file) next to the logs, the benchmark JSON and the run's metrics.json.
#
# Usage (repository root):  OUT=gpu_out bash benchmarks/gpu_check.sh
#
# Wheels: fill `wheels/` (or WHEELS=dir) once on a machine with network, for the
# GPU machine's Python (3.11 here) and platform:
#   pip download -d wheels --only-binary=:all: --python-version 3.11 \
#     --platform manylinux_2_27_x86_64 --platform manylinux2014_x86_64 \
#     'jax[cuda12]==0.10.2' optax numpy opencv-python-headless pillow absl-py \
#     ml-collections pytest scipy scikit-image plyfile
# (jax[cuda12] pulls jaxlib, jax-cuda12-plugin, jax-cuda12-pjrt and the nvidia-* CUDA
# 12 runtime wheels, ~3 GB.) If the GPU machine already has a Python with jax[cuda12]
# 0.10.2, set PYTHON=/path/to/python to skip step 1.
set -u
cd "$(dirname "$0")/.."
OUT=${OUT:-gpu_check_out}
WHEELS=${WHEELS:-wheels}
ENV_DIR=${ENV_DIR:-/tmp/fd_jax_gpu_env}
mkdir -p "$OUT"
STEPS="$OUT/steps.jsonl"
: > "$STEPS"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # report real memory use, share the GPU

step() {  # step NAME LIMIT_S COMMAND...
  local name=$1 limit=$2; shift 2
  local t0=$SECONDS rc
  timeout "$limit" "$@" > "$OUT/$name.log" 2>&1
  rc=$?
  local status=ok
  if [ $rc -eq 124 ] || [ $rc -eq 137 ]; then status=timeout; elif [ $rc -ne 0 ]; then status=failed; fi
  printf '{"step": "%s", "status": "%s", "rc": %d, "seconds": %d, "limit_s": %d, "log": "%s.log"}\n' \
    "$name" "$status" "$rc" "$((SECONDS - t0))" "$limit" "$name" >> "$STEPS"
  echo "$name: $status ($((SECONDS - t0)) s)"
  return $rc
}

if [ -z "${PYTHON:-}" ]; then
  if [ ! -d "$WHEELS" ]; then
    echo "no $WHEELS/ folder: see the header of this script" | tee "$OUT/setup.log"
    printf '{"step": "setup", "status": "failed", "rc": 2, "seconds": 0, "limit_s": 0, "log": "setup.log"}\n' >> "$STEPS"
  else
    step setup 150 bash -c "python3 -m venv '$ENV_DIR' && '$ENV_DIR/bin/pip' install -q \
      --no-index --find-links '$WHEELS' 'jax[cuda12]==0.10.2' optax numpy \
      opencv-python-headless pillow absl-py ml-collections pytest scipy scikit-image plyfile"
  fi
  PYTHON="$ENV_DIR/bin/python"
fi

step device 60 "$PYTHON" -c "
import jax, json
d = jax.devices()[0]
print(json.dumps(dict(jax=jax.__version__, platform=d.platform, device=d.device_kind)))
assert d.platform == 'gpu', 'no GPU visible to jax'"

step tests 210 "$PYTHON" -m pytest -q -m 'not slow' tests/rasterizer_test.py \
  --junitxml="$OUT/rasterizer_tests.xml"

step bench 150 "$PYTHON" benchmarks/rasterize_bench.py --repeats 5 \
  --scenes 10k_256,rgbd_320x576,rgbd_680x1200 --out "$OUT/rasterize_bench.json"

RUN_DIR="$OUT/paper_run"
rm -rf "$RUN_DIR"
step paper_one_merge 150 "$PYTHON" experiments/complete_scene.py \
  --config configs/default.py:paper --config.schedule.angles='(10.0,)' \
  --config.output.turntable=False --workdir "$RUN_DIR"

SUMMARY_PY=$PYTHON
[ -x "$SUMMARY_PY" ] || SUMMARY_PY=python3
"$SUMMARY_PY" - "$OUT" <<'EOF'
import json, os, sys
out = sys.argv[1]
steps = [json.loads(line) for line in open(os.path.join(out, "steps.jsonl"))]
summary = {"ok": all(s["status"] == "ok" for s in steps), "steps": steps}
for key, name in (("benchmark", "rasterize_bench.json"),
                  ("paper_metrics", "paper_run/metrics.json")):
  path = os.path.join(out, name)
  if os.path.exists(path):
    with open(path) as f:
      summary[key] = json.load(f)
with open(os.path.join(out, "gpu_check.json"), "w") as f:
  json.dump(summary, f, indent=1)
print("wrote", os.path.join(out, "gpu_check.json"), "ok" if summary["ok"] else "NOT ok")
EOF
