#!/usr/bin/env bash
# One-call GPU check of dyn3d: CUDA parity tests, rasterizer timings (dyn3d vs gsplat 1.5.3's CUDA
# kernels where they build), a tiny Kinematic-GSPO step and `bench eval` of the tiny VLM on CUDA.
#
#   bash benchmarks/gpu_check.sh             # on a machine with one CUDA GPU, < 8 minutes
#   bash benchmarks/gpu_check.sh --dry-run   # anywhere: probes the environment, writes the JSON
#                                            # with every GPU step recorded as skipped
#
# Writes one JSON to $OUT/gpu_check.json when $OUT is set, else ./gpu_check.json (atomically, at
# the end, and also after every step so a killed run leaves what it finished). The GPU machine
# may have no network: dyn3d runs from this checkout (PYTHONPATH, nothing installed), an existing
# torch is used as it is, and every missing package is named in the JSON ("missing"). A pip
# install of missing packages is tried only when the index answers, pinned so torch is never
# replaced. Budget: GPU_CHECK_BUDGET_S seconds in all (default 450); a step that would not fit
# is recorded as skipped ("out of time").
#
# GPU_CHECK_DEVICE=cpu (with e.g. GPU_CHECK_RENDER_N=5000) runs every step on the CPU instead: a
# smoke test of this script's own logic on a machine without a GPU; its numbers mean nothing.
set -u -o pipefail

DRY_RUN=0
for a in "$@"; do
  case "$a" in
    --dry-run) DRY_RUN=1 ;;
    -h|--help) sed -n '2,15p' "$0"; exit 0 ;;
    *) echo "gpu_check.sh: unknown argument $a (use --dry-run or --help)" >&2; exit 2 ;;
  esac
done

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"
if [ -n "${OUT:-}" ]; then mkdir -p "$OUT"; JSON="$OUT/gpu_check.json"; else JSON="$ROOT/gpu_check.json"; fi
BUDGET=${GPU_CHECK_BUDGET_S:-450}
DEV=${GPU_CHECK_DEVICE:-cuda}
RENDER_N=${GPU_CHECK_RENDER_N:-100000}
WORK=$(mktemp -d "${TMPDIR:-/tmp}/dyn3d-gpu-check.XXXXXX")
mkdir -p "$WORK/steps"
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"
export PYTHONUNBUFFERED=1 TOKENIZERS_PARALLELISM=false HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1
STEP_NO=0
START=$SECONDS

# ---------------------------------------------------------------- a python that has torch
PY=""
for cand in "${PYTHON:-}" "$ROOT/.venv/bin/python" python3 python; do
  [ -n "$cand" ] || continue
  command -v "$cand" >/dev/null 2>&1 || continue
  if "$cand" -c "import torch" >/dev/null 2>&1; then PY=$cand; break; fi
done
SYS_PY=$(command -v python3 || command -v python || true)  # stdlib only: JSON assembly
if [ -z "$SYS_PY" ]; then echo "gpu_check.sh: no python3 on PATH" >&2; exit 1; fi

# ---------------------------------------------------------------- JSON assembly (stdlib only)
assemble() {
  "$SYS_PY" - "$WORK" "$JSON" "$DRY_RUN" "$((SECONDS - START))" <<'PYEOF'
import json, os, sys
from pathlib import Path
work, out, dry, elapsed = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3] == "1", int(sys.argv[4])
def load(p):
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError) as e:
        return {"unreadable": f"{p.name}: {e}"}
env = load(work / "env.json") if (work / "env.json").exists() else {}
steps = {}
for meta in sorted((work / "steps").glob("*.json")):
    s = load(meta)
    res = work / f"{s.get('name')}.result.json"
    if res.exists():
        s["result"] = load(res)
    log = work / f"{s.get('name')}.log"
    if log.exists() and s.get("status") != "passed":
        s["log_tail"] = log.read_text(errors="replace").splitlines()[-40:]
    if s.get("name") == "parity_tests" and s.get("status") == "passed" and \
            s.get("result", {}).get("counts", {}).get("passed", 0) == 0:
        # pytest exits 0 when every test skips: on a GPU that means CUDA was not usable
        s["status"], s["reason"] = "failed", "no parity test ran (all skipped; see result.tests)"
    steps[s["name"]] = s
doc = {"dry_run": dry, "device": os.environ.get("GPU_CHECK_DEVICE", "cuda"), "work_dir": str(work),
       "elapsed_s": elapsed, "environment": env, "steps": steps,
       # gsplat's kernels and a pip install are optional: their failure is reported, not fatal
       "passed": all(s.get("status") in ("passed", "skipped") for k, s in steps.items()
                     if k not in ("gsplat_build", "install_missing"))
                 and any(s.get("status") == "passed" for s in steps.values()) and not dry
                 and os.environ.get("GPU_CHECK_DEVICE", "cuda").startswith("cuda")}
tmp = out.with_name(out.name + ".tmp")
tmp.write_text(json.dumps(doc, indent=2) + "\n")
os.replace(tmp, out)
PYEOF
}

# record NAME STATUS SECONDS RC REASON
record() {
  STEP_NO=$((STEP_NO + 1))
  "$SYS_PY" -c 'import json,sys; n,s,t,rc,why=sys.argv[1:6]; print(json.dumps({"name":n,"status":s,"seconds":float(t),"rc":None if rc=="" else int(rc),"reason":why or None}))' \
    "$1" "$2" "$3" "$4" "$5" > "$WORK/steps/$(printf %02d $STEP_NO)_$1.json"
  assemble
}

SKIP_ALL=""  # reason every GPU step is skipped, if any

# run_step NAME CAP_S CMD...: runs CMD under a timeout that fits the budget; its stdout+stderr go to
# $WORK/NAME.log, and a step may write $WORK/NAME.result.json with its numbers.
run_step() {
  local name=$1 cap=$2; shift 2
  local left=$((BUDGET - (SECONDS - START) - 10))
  if [ -n "$SKIP_ALL" ]; then record "$name" skipped 0 "" "$SKIP_ALL"; return 0; fi
  if [ "$left" -lt 20 ]; then record "$name" skipped 0 "" "out of time (budget ${BUDGET}s)"; return 0; fi
  local t=$(( cap < left ? cap : left ))
  echo "== $name (timeout ${t}s)" >&2
  local t0=$SECONDS rc=0
  timeout --kill-after=10 "$t" "$@" > "$WORK/$name.log" 2>&1 || rc=$?
  local status=passed why=""
  if [ "$rc" -eq 124 ] || [ "$rc" -eq 137 ]; then status=timeout; why="ran past ${t}s"
  elif [ "$rc" -ne 0 ]; then status=failed; why="exit status $rc"; fi
  echo "   $status in $((SECONDS - t0))s" >&2
  record "$name" "$status" "$((SECONDS - t0))" "$rc" "$why"
}

# ---------------------------------------------------------------- environment
"$SYS_PY" - "$WORK/env.json" "$PY" <<'PYEOF'
import importlib.util, json, platform, shutil, subprocess, sys
out, py = sys.argv[1], sys.argv[2]
env = {"python_with_torch": py or None, "host_python": sys.executable, "platform": platform.platform()}
smi = shutil.which("nvidia-smi")
if smi:
    r = subprocess.run([smi, "--query-gpu=name,memory.total,driver_version", "--format=csv,noheader"],
                       capture_output=True, text=True)
    env["nvidia_smi"] = r.stdout.strip() or r.stderr.strip()
else:
    env["nvidia_smi"] = None
env["nvcc"] = shutil.which("nvcc")
if py:
    probe = r'''
import importlib.util, json
import torch
mods = ["numpy", "scipy", "kornia", "pytorch_kinematics", "cv2", "trimesh", "PIL", "yaml", "tqdm",
        "matplotlib", "transformers", "peft", "accelerate", "safetensors", "tokenizers", "pytest",
        "gsplat", "ninja"]
print(json.dumps({"torch": torch.__version__, "torch_cuda": torch.version.cuda,
                  "cuda_available": torch.cuda.is_available(),
                  "gpu_name": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
                  "bf16_supported": bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported()),
                  "missing": [m for m in mods if importlib.util.find_spec(m) is None]}))
'''
    r = subprocess.run([py, "-c", probe], capture_output=True, text=True)
    try:
        env.update(json.loads(r.stdout.strip().splitlines()[-1]))
    except (IndexError, ValueError):
        env["probe_error"] = (r.stderr or r.stdout)[-2000:]
else:
    env["error"] = "no python with torch found (tried $PYTHON, .venv/bin/python, python3, python)"
open(out, "w").write(json.dumps(env))
PYEOF
envget() { "$SYS_PY" -c 'import json,sys; v=json.load(open(sys.argv[1])).get(sys.argv[2]); print(" ".join(v) if isinstance(v, list) else ("" if v is None else v))' "$WORK/env.json" "$1"; }
MISSING=$(envget missing)
if [ -z "$PY" ]; then SKIP_ALL="no python with torch on this machine (install a CUDA build of torch first)"
elif [ "$DRY_RUN" = 1 ]; then SKIP_ALL="--dry-run (no GPU work)"
elif [[ "$DEV" == cuda* ]] && [ "$(envget cuda_available)" != "True" ]; then
  SKIP_ALL="torch $(envget torch) sees no CUDA device"
fi
assemble

# ---------------------------------------------------------------- missing packages (only if pip works)
if [ -z "$SKIP_ALL" ] && [ -n "$MISSING" ] && [[ "$DEV" == cuda* ]]; then  # a CPU smoke run installs nothing
  # PyPI names of the import names; torch stays as it is (a constraint pins its version)
  PKGS=$(echo "$MISSING" | sed -e 's/\bcv2\b/opencv-python-headless/' -e 's/\bPIL\b/pillow/' \
          -e 's/\byaml\b/pyyaml/' -e 's/\bpytorch_kinematics\b/pytorch-kinematics/' \
          -e 's/\bgsplat\b/gsplat==1.5.3 jaxtyping rich/')
  echo "torch==$("$PY" -c 'import torch; print(torch.__version__)')" > "$WORK/constraints.txt"
  run_step install_missing 90 "$PY" -m pip install --disable-pip-version-check --timeout 10 --retries 0 \
    -c "$WORK/constraints.txt" $PKGS
fi

# ---------------------------------------------------------------- gsplat's CUDA kernels (background)
# gsplat 1.5.3 JIT-compiles its extension on first use (nvcc + ninja, minutes): start it now, in
# parallel with the parity tests, and give it until the rasterizer timings start.
GSPLAT_PID=""
GS_T=$(( BUDGET - 250 > 30 ? BUDGET - 250 : 30 ))
if [ -n "$SKIP_ALL" ] || [[ "$DEV" != cuda* ]]; then
  record gsplat_build skipped 0 "" "${SKIP_ALL:-GPU_CHECK_DEVICE=$DEV}"
else
  ( t0=$SECONDS
    timeout "$GS_T" "$PY" -c '
import gsplat, torch
from gsplat.cuda._backend import _C
assert _C is not None, "gsplat CUDA extension did not load"
m = torch.zeros(1, 3, device="cuda"); m[0, 2] = 2
img, _, _ = gsplat.rasterization(m, torch.tensor([[1.0, 0, 0, 0]], device="cuda"), torch.full((1, 3), 0.1, device="cuda"),
    torch.ones(1, device="cuda") * 0.9, torch.ones(1, 3, device="cuda"), torch.eye(4, device="cuda")[None],
    torch.tensor([[[20.0, 0, 8], [0, 20.0, 8], [0, 0, 1]]], device="cuda"), 16, 16)
print("gsplat", gsplat.__version__, "built; centre pixel", float(img[0, 8, 8, 0]))
' > "$WORK/gsplat_build.log" 2>&1; echo "$? $((SECONDS - t0))" > "$WORK/gsplat_build.rc" ) &
  GSPLAT_PID=$!
fi

# ---------------------------------------------------------------- 1. CUDA parity tests
run_step parity_tests 180 "$PY" -m pytest -q -ra -p no:cacheprovider -o addopts="" -m gpu \
  tests/test_render_gpu.py tests/test_rl_gpu.py --junitxml="$WORK/parity.xml"
if [ -f "$WORK/parity.xml" ]; then
  "$SYS_PY" - "$WORK/parity.xml" "$WORK/parity_tests.result.json" <<'PYEOF'
import json, sys, xml.etree.ElementTree as ET
root = ET.parse(sys.argv[1]).getroot()
cases = []
for tc in root.iter("testcase"):
    state = "passed"
    for tag in ("failure", "error", "skipped"):
        el = tc.find(tag)
        if el is not None:
            state = {"failure": "failed", "error": "error", "skipped": "skipped"}[tag]
            cases.append({"test": f"{tc.get('classname')}::{tc.get('name')}", "state": state,
                          "seconds": float(tc.get("time", 0)), "message": (el.get("message") or "")[:300]})
            break
    else:
        cases.append({"test": f"{tc.get('classname')}::{tc.get('name')}", "state": state,
                      "seconds": float(tc.get("time", 0))})
counts = {s: sum(c["state"] == s for c in cases) for s in ("passed", "failed", "error", "skipped")}
json.dump({"counts": counts, "tests": cases}, open(sys.argv[2], "w"))
PYEOF
  assemble
fi

# ---------------------------------------------------------------- gsplat build result
IMPLS="dyn3d"
if [ -n "$GSPLAT_PID" ]; then
  wait "$GSPLAT_PID" 2>/dev/null
  read -r grc gsec < "$WORK/gsplat_build.rc" || { grc=1; gsec=0; }
  if [ "$grc" = 0 ]; then
    IMPLS="dyn3d gsplat-cuda"; record gsplat_build passed "$gsec" "$grc" ""
  else
    why="gsplat 1.5.3's CUDA rasterization did not build or load here (exit $grc; see log_tail); timings are dyn3d only"
    [ "$grc" = 124 ] && why="gsplat 1.5.3's CUDA extension did not build within ${GS_T} s; timings are dyn3d only"
    record gsplat_build failed "$gsec" "$grc" "$why"
  fi
fi

# ---------------------------------------------------------------- 2. rasterizer timings
run_step render_100k_256 100 "$PY" benchmarks/bench_render.py --device "$DEV" --impls $IMPLS \
  --sizes "$RENDER_N" --resolutions 256x256 --modes fwd fwdbwd --repeats 3 --timeout 60 \
  --out "$WORK/bench_render.jsonl"
if [ -f "$ROOT/../shared/data/test_garden.npz" ] || [ -f "$ROOT/shared/data/test_garden.npz" ]; then
  run_step render_garden 100 "$PY" benchmarks/bench_render.py --device "$DEV" --impls $IMPLS --garden \
    --modes fwd fwdbwd --repeats 3 --timeout 60 --out "$WORK/bench_render.jsonl"
else
  record render_garden skipped 0 "" "../shared/data/test_garden.npz is not on this machine"
fi
if [ -f "$WORK/bench_render.jsonl" ]; then
  "$SYS_PY" -c 'import json,sys; rows=[json.loads(l) for l in open(sys.argv[1]) if l.strip()]; json.dump({"rows": rows}, open(sys.argv[2], "w"))' \
    "$WORK/bench_render.jsonl" "$WORK/render_timings.result.json"
  "$PY" benchmarks/bench_render.py --table --out "$WORK/bench_render.jsonl" > "$WORK/render_timings.md" 2>&1 || true
  "$SYS_PY" -c 'import json,sys; d=json.load(open(sys.argv[1])); d["markdown"]=open(sys.argv[2]).read(); json.dump(d, open(sys.argv[1], "w"))' \
    "$WORK/render_timings.result.json" "$WORK/render_timings.md"
  record render_timings passed 0 0 ""
fi

# ---------------------------------------------------------------- 3. tiny VLM, GSPO step, bench eval
run_step tiny_vlm 60 "$PY" -c "from dyn3d.models import build_tiny_vlm; print(build_tiny_vlm('$WORK/tiny'))"
run_step gspo_step 90 "$PY" - "$WORK/tiny" "$WORK/gspo" "$WORK/gspo_step.result.json" <<'PYEOF'
import json, sys, time
import numpy as np
import torch
from PIL import Image
from dyn3d.rl import GSPOConfig, KinematicGSPO, RLDataset
tiny, out, res = sys.argv[1:4]
rng = np.random.default_rng(0)
truth = {"ground_truth_answer": "B", "motion_truth": {"total_distance": 2.0, "displacement_distance": 1.0,
         "displacement_vector": [0.0, 0.0, 1.0], "rotation_angle": 30.0, "average_speed": 0.2}}
rows = [{"prompt": "<image><image>How far did the camera move? A. 0 m B. 2 m C. 5 m D. 9 m",
         "images": [Image.fromarray(rng.integers(0, 255, (56, 56, 3), dtype=np.uint8)) for _ in range(2)],
         "answer": json.dumps(truth), "sample_id": f"s{i}"} for i in range(4)]
cfg = GSPOConfig(model_name_or_path=tiny, output_dir=out, dtype="bfloat16", max_steps=3, max_new_tokens=16,
                 num_prompts_per_rollout=2, num_generations=4, warmup_steps=0, save_steps=100,
                 progress_bar=False, max_pixels=None)
trainer = KinematicGSPO(cfg, train_dataset=RLDataset(rows))
t0 = time.perf_counter()
trainer.train()
wall = time.perf_counter() - t0
dev = next(p for p in trainer._unwrapped.parameters() if p.requires_grad).device
cuda = torch.cuda.is_available()
json.dump({"device": str(dev), "gpu_name": torch.cuda.get_device_name() if cuda else None,
           "dtype": "bfloat16", "steps": 3, "wall_s": round(wall, 3), "steps_per_s": round(3 / wall, 4),
           "cuda_peak_mb": round(torch.cuda.max_memory_allocated() / 2**20, 1) if cuda else None,
           "history": trainer.history}, open(res, "w"), default=str)
print(json.load(open(res))["steps_per_s"], "steps/s on", dev)
PYEOF
run_step bench_build 90 "$PY" -m dyn3d bench build --synthetic 1 --room-gaussians 3000 --width 96 \
  --height 64 --trajectory-frames fast=12,smooth=24,slow=36,rotation=12,translation=12 --device "$DEV" \
  --no-contact-sheets --no-progress --out "$WORK/bench"
run_step bench_eval 90 "$PY" -m dyn3d bench eval --data "$WORK/bench" --model "hf:$WORK/tiny" \
  --device "$DEV" --dtype bfloat16 --max-new-tokens 16 --batch-size 8 --no-progress --no-plots \
  --out "$WORK/eval"
if [ -f "$WORK/eval/results.jsonl" ]; then
  "$SYS_PY" - "$WORK" <<'PYEOF'
import json, sys
from pathlib import Path
w = Path(sys.argv[1])
meta = json.loads(sorted((w / "steps").glob("*_bench_eval.json"))[-1].read_text())
n = sum(1 for line in (w / "eval" / "results.jsonl").read_text().splitlines() if line.strip())
summary = json.loads((w / "eval" / "summary.json").read_text()) if (w / "eval" / "summary.json").exists() else None
json.dump({"questions": n, "wall_s_including_load": meta["seconds"],
           "questions_per_s_including_load": round(n / max(meta["seconds"], 1e-9), 3),
           "summary": summary}, open(w / "bench_eval.result.json", "w"))
PYEOF
fi

assemble
echo "gpu_check: wrote $JSON ($((SECONDS - START)) s)" >&2
"$SYS_PY" -c 'import json,sys; d=json.load(open(sys.argv[1])); [print("  %-18s %-8s %s" % (k, v["status"], v.get("reason") or "")) for k,v in d["steps"].items()]' "$JSON" >&2
rm -rf "$WORK/tiny" "$WORK/gspo"  # keep logs; drop checkpoints
if [ "$DRY_RUN" = 1 ]; then exit 0; fi
"$SYS_PY" -c 'import json,sys; sys.exit(0 if json.load(open(sys.argv[1]))["passed"] else 1)' "$JSON"
