# Time-boxed, resumable IRHairNet training on any CUDA box: sample builders fill the data
# folder while the network trains on what is there (each 500-step chunk re-lists it).
# Call it again to go on: the run resumes from its checkpoint and the build from its folder.
#   bash scripts/gpu/train.sh coarse|fine
#   TRAIN_SECONDS (default 420), WAIT_SECONDS (head start of the builders, default 60 on an
#   empty folder, else 0), LR (default 1e-4), DECAY (lr halving period in steps: 3000
#   coarse, 800 fine), INIT (default weights/irhairnet.pt; used only when the run has no
#   checkpoint), LUM_BLUR (fine: luminance blur sigma, default 0), CALIBRATE (fine: 1 picks
#   the occupancy threshold after training, default 1); see env.sh for the folders.
# Results: $RESULTS/irhairnet_<stage>.pt and log_<stage>_s<SEED>.csv.
set -eo pipefail
STAGE=${1:?usage: train.sh coarse|fine}
case $STAGE in coarse|fine) ;; *) echo "stage must be coarse or fine"; exit 2;; esac
source scripts/gpu/env.sh
TRAIN_SECONDS=${TRAIN_SECONDS:-420}
if ls "$D"/sample_*.npz >/dev/null 2>&1; then WAIT_SECONDS=${WAIT_SECONDS:-0}; else WAIT_SECONDS=${WAIT_SECONDS:-60}; fi
init=()
if [ "$STAGE" = coarse ] || [ ! -f "$RUN/irhairnet_coarse.pt" ]; then init=(--init ${INIT:-weights/irhairnet.pt}); fi
extra=()
if [ "$STAGE" = coarse ]; then decay=${DECAY:-3000}; else decay=${DECAY:-800}; extra=(--luminance-blur ${LUM_BLUR:-0}); fi
start_builders $((WAIT_SECONDS + TRAIN_SECONDS))
sleep $WAIT_SECONDS
builders_alive
train_streamed $STAGE --lr ${LR:-1e-4} --lr-decay-every $decay --time-limit $TRAIN_SECONDS "${init[@]}" "${extra[@]}"
wait $builders || true
cp "$RUN/log_$STAGE.csv" "$RESULTS/log_${STAGE}_s${SEED}.csv"
if [ "$STAGE" = fine ] && [ "${CALIBRATE:-1}" = 1 ]; then
  OMP_NUM_THREADS=4 python3 scripts/train_recipe.py calibrate --data "$D" --run "$RUN" --which fine \
    --max-samples 6 --device cuda | cut -c1-300
fi
cp "$RUN/irhairnet_$STAGE.pt" "$RESULTS/"
echo "weights: $RESULTS/irhairnet_$STAGE.pt"
