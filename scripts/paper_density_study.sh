#!/usr/bin/env bash
# The paper-preset density study (issue 4 acceptance): exponential-model data (the paper's first
# curriculum step), the paper's 2x256 LSTM for 500 epochs, density accuracy against the ideal
# predictor. Every step resumes: rerun the script after an interruption and finished work is
# kept (campaign shards, training epochs). About 40 s per epoch on one CPU core (5.5 h); pass
# DEVICE=cuda on a GPU. OUT defaults to runs/paper. CASES, EPOCHS, N_TRAIN, N_VAL override the
# paper's 6000 / 500 / 4000 / 1000 (for a smoke test). The paper preset feeds the deviation input
# and corrects the measured-density baseline; INPUTS=measured BASELINE=none trains the paper's
# exact formulation (use another MODEL_DIR to keep both networks).
set -euo pipefail
OUT=${OUT:-runs/paper}
DEVICE=${DEVICE:-auto}
R=${RHOGUIDE:-rhoguide}
CASES=${CASES:-6000}
over=()
[ -n "${EPOCHS:-}" ] && over+=(--epochs "$EPOCHS")
[ -n "${N_TRAIN:-}" ] && over+=(--n-train "$N_TRAIN")
[ -n "${N_VAL:-}" ] && over+=(--n-val "$N_VAL")
[ -n "${INPUTS:-}" ] && over+=(--inputs "$INPUTS")        # measured: the paper's inputs
[ -n "${BASELINE:-}" ] && over+=(--baseline "$BASELINE")  # none: the paper's outputs
if [ ! -f "$OUT/camp/cases.nc" ]; then
  resume=(); [ -f "$OUT/camp/config.json" ] && resume=(--resume)
  "$R" campaign --estimator exponential --cases "$CASES" --seed 11 --save-dataset \
    --out "$OUT/camp" "${resume[@]}" --no-progress
fi
[ -f "$OUT/data.nc" ] || "$R" dataset --from-campaign "$OUT/camp" --out "$OUT/data.nc"
MODEL_DIR=${MODEL_DIR:-$OUT/model}
resume=(); [ -f "$MODEL_DIR/last.pt" ] && resume=(--resume)
"$R" train --dataset "$OUT/data.nc" --preset paper --device "$DEVICE" --out "$MODEL_DIR" \
  "${resume[@]}" "${over[@]}" --no-progress
"$R" evaluate-density --model "$MODEL_DIR/best.pt" --dataset "$OUT/data.nc" \
  --out "$MODEL_DIR/density" --json > "$MODEL_DIR/density_error.json"
echo "wrote $MODEL_DIR/density_error.json"
