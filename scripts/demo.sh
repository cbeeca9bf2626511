#!/usr/bin/env bash
# The main job end to end on the embedded default data, sized for a laptop CPU:
# prepare (encode + SVD) → reconstruct → train → generate (+ gallery) → evaluate.
# Usage: scripts/demo.sh [python]   (make demo passes the project's venv)
set -euo pipefail
PY=${1:-python}
OUT=${DEMO_DIR:-outputs/demo}
N=${DEMO_SHAPES:-300}
STEPS=${DEMO_STEPS:-6000}
D=${DEMO_D:-128}
COMMON="data.num_shapes=$N data.select=all data.select_n=null encoder.resolution=64"   # the basis on every non-held-out shape

echo "== 1/4 prepare + reconstruct: $N procedural chairs at 64³ → basis; 24 fit + 24 held-out shapes rebuilt from d=$D features"
$PY generate.py mode=reconstruct $COMMON d=$D max_shapes=24 out_dir=$OUT/reconstruct

echo "== 2/4 train: EDM on d=$D spectral features, $STEPS steps"
# guide.enabled=false: the demo's denoiser is already mlp_small, the size of the default guide (a guide must be weaker)
$PY train.py $COMMON d=$D trainer.max_steps=$STEPS model=mlp_small guide.enabled=false train_rows=fit num_threads=1 hydra.run.dir=$OUT/train

echo "== 3/4 generate: 16 new chairs + gallery.png"
$PY generate.py run_dir=$OUT/train num_samples=16

echo "== 4/4 evaluate: MMD / COV / 1-NNA / JSD against held-out chairs"
$PY evaluate.py run_dir=$OUT/train

echo "Done. Open $OUT/train/eval/report.html in a browser (metrics with the baselines, galleries, settings); tensorboard --logdir $OUT"
