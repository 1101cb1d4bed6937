# Time-boxed, resumable hair-segmenter training on any CUDA box (minutes; see docs/hairseg.md).
#   bash scripts/gpu/train_hairseg.sh DATA     DATA: photos with hair masks (NAME.jpg +
#   NAME_hair.png; a folder tree with */train splits, or a packed .npz from
#   `python -m nets.train_hairseg pack`)
#   TRAIN_SECONDS (default 480), STEPS (default 20000, the cosine schedule's length),
#   BATCH (default 32), LR (default 2e-3), SIZE (network input px, default 320),
#   WORKERS (loader processes, default: CPU cores - 1); WORK / RESULTS as in env.sh.
# Call it again to go on (resumes WORK/hairseg_run). Results: $RESULTS/hairseg.pt + log.
set -eo pipefail
DATA=${1:?usage: train_hairseg.sh DATA}
export PYTHONPATH=$PWD:$PYTHONPATH PYTHONUNBUFFERED=1
WORK=${WORK:-$HOME/hdhair-gpu}; RESULTS=${RESULTS:-$WORK/results}; RUN=$WORK/hairseg_run
mkdir -p "$RESULTS"
resume=(); [ -f "$RUN/checkpoints/latest.pt" ] && resume=(--resume)
cores=$(nproc 2>/dev/null || echo 8)
python3 -m nets.train_hairseg train --data "$DATA" --out "$RUN" --device cuda \
  --steps ${STEPS:-20000} --time-limit-s ${TRAIN_SECONDS:-480} --batch-size ${BATCH:-32} --lr ${LR:-2e-3} \
  --size ${SIZE:-320} --workers ${WORKERS:-$(( cores > 1 ? cores - 1 : 1 ))} "${resume[@]}"
cp "$RUN/hairseg.pt" "$RUN/log.csv" "$RESULTS/"
echo "weights: $RESULTS/hairseg.pt (judge with: hdhair eval hairseg --data TEST_SPLIT --weights $RESULTS/hairseg.pt)"
