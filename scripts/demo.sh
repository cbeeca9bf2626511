#!/usr/bin/env bash
# The main job end to end on the embedded default data, sized for a laptop CPU (~10 minutes on two
# cores; the size is measured in docs/performance.md, "make demo"):
# prepare (encode + SVD) → reconstruct → train → generate (+ gallery) → evaluate (+ report.html).
# It is the default run made smaller where that is cheap — fewer chairs (3000, so 2400 training
# rows on a basis of 1000), fewer and larger steps (4000 at batch 256: on two cores a batch of 256
# trains 1.7× the rows per second of the default's 64) — and the same where it makes chairs: every
# training row projected and trained on, the default network with its autoguidance guide, the power EMA.
# Usage: scripts/demo.sh [python]   (make demo passes the project's venv); DEMO_* variables resize it.
set -euo pipefail
PY=${1:-python}
OUT=${DEMO_DIR:-outputs/demo}
N=${DEMO_SHAPES:-3000}
STEPS=${DEMO_STEPS:-4000}
BATCH=${DEMO_BATCH:-256}
REFS=${DEMO_REFERENCES:-200}
# At 64³ with k = 1 and a basis of 1000 (experiment=chairs64, the default before issue 24): the 128³
# default encodes 8× the voxels and would not fit ten minutes; DEMO_RESOLUTION=128 DEMO_K=8 DEMO_FIT=4000 is it.
COMMON="data.num_shapes=$N encoder.resolution=${DEMO_RESOLUTION:-64} encoder.tanh_scale=${DEMO_K:-1} data.select_n_max=${DEMO_FIT:-1000}"
COMMON="$COMMON encoder.pictures=${DEMO_PICTURES:-false} paths.cache_dir=${DEMO_CACHE:-.cache}"   # data=chairs: 10 % validation, 10 % test, basis on min(1000, rest)

echo "== 1/4 prepare + reconstruct: $N procedural chairs at ${DEMO_RESOLUTION:-64}³ → spectral basis; 2 shapes per split rebuilt from d=512 features"
$PY generate.py mode=reconstruct $COMMON d=512 max_shapes=2 n_points=10000 out_dir=$OUT/reconstruct

echo "== 2/4 train: EDM on d=512 spectral features of every training chair, $STEPS steps of $BATCH rows (guide beside it)"
# Chosen on the validation chairs (docs/performance.md, "make demo"): guide.weight=4 (the default's is 3;
# single-component samples 32 → 40.5 %) and batch 256 at lr 2e-3, decayed linearly to 0 over the last
# third (single 38.6 → 42.6 % of 500 samples against 9000 steps at batch 64, in less time); the guide
# trains the whole run, as measured (guide.train_steps, the default's 5000, was chosen on 40 000 steps);
# the EMA is session 7's γ = 2, as measured (the 128³ default's 0 was chosen on 40 000 steps).
$PY train.py $COMMON trainer.max_steps=$STEPS batch_size=$BATCH optim.lr=${DEMO_LR:-2e-3} scheduler.decay_steps=$((STEPS / 3)) \
  guide.weight=${DEMO_GUIDANCE:-4} guide.train_steps=null ema.gamma=2.0 monitor.preview_every_n_steps=$((STEPS / 2)) hydra.run.dir=$OUT/train

echo "== 3/4 generate: 16 new chairs + gallery.png"
$PY generate.py run_dir=$OUT/train num_samples=16

echo "== 4/4 evaluate: MMD / COV / 1-NNA / JSD / novelty on $REFS test chairs, with the oracle and Gaussian rows"
$PY evaluate.py run_dir=$OUT/train max_references=$REFS

echo "Done. Open $OUT/train/eval/report.html in a browser (metrics with the baselines, galleries, settings); tensorboard --logdir $OUT"
