#!/usr/bin/env bash
# Regenerate python/lvadcore/data/default_cnn.safetensors, the CNN that ships with lvadcore, and its
# conformal calibration (default_cnn.conformal.json).
#
#   scripts/train_default_model.sh
#
# Data: 600 patients of the default preset at the paper's four speeds (2000/2600/3000/3400 rpm), the
# six scenarios, the training protocol: out/train-100 (100 patients, seed 1: the training cohort of
# `lvadcore reproduce --full`), out/train-200-seed2 (200 patients, seed 2) and out/train-300-seed4
# (300 patients, seed 4), each disjoint from the one before, generated when missing (14,400 runs; the
# seed-4 cohort took 219 s on 2 cores, 2026-12-23).
# Training: `lvadcore train --cv none --final-seeds 0,1`: two networks, seeds 0 and 1, each on every
# distinct window (dedupe) with AdamW (decoupled weight decay 1 of the convolution and linear
# weights), batch 1102, 4000 iterations, cosine learning rate from 3e-3, fp32, one torch thread each,
# side by side: 2629 and 2608 s on a 2-core AMD EPYC host (2026-12-23). The shipped file is their
# ensemble (the mean of the two estimates). With the same thread count, torch version and CPU type
# each member is reproduced bit for bit; its metadata carries its checksum, seed, settings and
# training-set fit, and the ensemble's the training cohorts' seeds (checked by lvadcore evaluate).
# Recalibration: `lvadcore recalibrate` refits the ensemble's output as a + b x estimate on the same
# 600 patients' distinct windows (least squares; it takes out the weight decay's pull toward the
# label mean, 2026-12-23: a = -0.339 mmHg, b = 1.020) and folds it into both members' output
# normalisation; the weights are unchanged.
# PRECISION=bf16 trains with bf16 autocast instead (faster on CPUs with AVX-512 BF16 or AMX, slower
# without; other weights), WEIGHT_DECAY=0 with plain Adam (the model shipped until 2026-12-22).
# Calibration: split-conformal 90 % intervals on out/test-30 (30 patients, seed 1001, disjoint from
# out/train-100; the held-out cohort of docs/reliability.md).
set -euo pipefail
cd "$(dirname "$0")/.."
LVADCORE=${LVADCORE:-.venv/bin/lvadcore}
DATA_A=${DATA_A:-out/train-100}
DATA_B=${DATA_B:-out/train-200-seed2}
DATA_C=${DATA_C:-out/train-300-seed4}
TEST=${TEST:-out/test-30}
OUT=${OUT:-out/default-model}
PRECISION=${PRECISION:-fp32}
WEIGHT_DECAY=${WEIGHT_DECAY:-1}
SPEEDS=2000,2600,3000,3400

if [[ ! -f "$DATA_A/runs.parquet" ]]; then
  "$LVADCORE" cohort --patients 100 --seed 1 --speeds "$SPEEDS" --scenarios all --protocol training \
    --no-figures --out "$DATA_A"
fi
if [[ ! -f "$DATA_B/runs.parquet" ]]; then
  "$LVADCORE" cohort --patients 200 --seed 2 --speeds "$SPEEDS" --scenarios all --protocol training \
    --no-figures --out "$DATA_B" --disjoint-from "$DATA_A"
fi
if [[ ! -f "$DATA_C/runs.parquet" ]]; then
  "$LVADCORE" cohort --patients 300 --seed 4 --speeds "$SPEEDS" --scenarios all --protocol training \
    --no-figures --out "$DATA_C" --disjoint-from "$DATA_B"
fi
if [[ ! -f "$TEST/runs.parquet" ]]; then
  "$LVADCORE" cohort --patients 30 --seed 1001 --protocol paper --no-figures --out "$TEST" \
    --disjoint-from "$DATA_A"
fi
"$LVADCORE" train --data "$DATA_A" "$DATA_B" "$DATA_C" --cv none --final-seeds 0,1 --workers 2 \
  --threads 2 --iterations 4000 --precision "$PRECISION" --weight-decay "$WEIGHT_DECAY" --resume --no-progress \
  --out "$OUT"
rm -f "$OUT/model.recalibrated.safetensors"
"$LVADCORE" recalibrate --model "$OUT/model.safetensors" --data "$DATA_A" "$DATA_B" "$DATA_C" \
  --out "$OUT/model.recalibrated.safetensors"
cp "$OUT/model.recalibrated.safetensors" python/lvadcore/data/default_cnn.safetensors
"$LVADCORE" conformal --model python/lvadcore/data/default_cnn.safetensors --data "$TEST" --alpha 0.1 \
  --out "$OUT/conformal" --save python/lvadcore/data/default_cnn.conformal.json
ls -l python/lvadcore/data/default_cnn.safetensors python/lvadcore/data/default_cnn.conformal.json
