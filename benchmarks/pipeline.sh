#!/usr/bin/env bash
# The whole pipeline at the paper's resolution, each stage timed (wall seconds, peak RSS):
#   prepare (encode + SVD) + reconstruct → train → generate → evaluate.
# Usage: benchmarks/pipeline.sh [python]
#   N=300 R=256 D=256 STEPS=5000 OUT=outputs/pipeline-r256 benchmarks/pipeline.sh .venv/bin/python
# Writes $OUT/stages.tsv (stage, seconds, peak MB) and prints it with the encode/SVD
# split that prepare_artifact records in the artifact's meta.json.
set -euo pipefail
PY=${1:-python}
N=${N:-300}
R=${R:-256}
D=${D:-256}
STEPS=${STEPS:-5000}
OUT=${OUT:-outputs/pipeline-r$R}
COMMON="data.num_shapes=$N data.select=all data.select_n=null encoder.resolution=$R"   # the basis on every non-held-out shape
mkdir -p "$OUT"
printf "stage\tseconds\tpeak_MB\n" > "$OUT/stages.tsv"
stage() {
  local name=$1; shift
  echo "== $name: $*"
  /usr/bin/time -f "%e %M" -o "$OUT/.time" "$@"
  read -r sec kb < "$OUT/.time"
  printf "%s\t%s\t%d\n" "$name" "$sec" "$((kb / 1024))" >> "$OUT/stages.tsv"
}
stage "prepare + reconstruct 8+8" $PY generate.py mode=reconstruct $COMMON d=$D max_shapes=8 out_dir="$OUT/reconstruct"
stage "train ($STEPS steps)" $PY train.py $COMMON d=$D trainer.max_steps=$STEPS model=mlp_small train_rows=fit num_threads=1 hydra.run.dir="$OUT/train"
stage "generate 16" $PY generate.py run_dir="$OUT/train" num_samples=16
stage "evaluate" $PY evaluate.py run_dir="$OUT/train"
echo
column -t -s $'\t' "$OUT/stages.tsv"
$PY - "$OUT" <<'PY'
import json, sys
from pathlib import Path
run = json.loads((Path(sys.argv[1]) / "train" / "run.json").read_text()) if (Path(sys.argv[1]) / "train" / "run.json").exists() else {}
art = run.get("artifact_dir") or run.get("artifact", {}).get("dir")
metas = [Path(art) / "meta.json"] if art else list(Path(".cache").rglob("meta.json"))
for m in metas:
    meta = json.loads(m.read_text())
    if meta.get("row_settings", {}).get("resolution") == int(__import__("os").environ.get("R", "256")):
        print(f"artifact {m.parent}: encode {meta.get('encode_seconds', float('nan')):.0f} s, SVD {meta.get('svd_seconds', float('nan')):.1f} s")
PY
