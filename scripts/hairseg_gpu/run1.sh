#!/bin/bash
# call 1: bce_dice and bce in parallel (7 loader workers each), cosine over the time box;
# compared by held-out IoU at the end (val.json, log.csv)
set -o pipefail
export PYTHONUNBUFFERED=1 PYTHONPATH=.
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
python3 -c "import torch,cv2;print(torch.__version__,cv2.__version__,torch.cuda.is_available())"
TL=${TL:-420}
STEPS=${STEPS:-24000}
for L in bce bce_dice; do
  python3 -m nets.train_hairseg train --data data/train.npz --out /tmp/runs/$L --steps $STEPS --time-limit-s $TL \
    --batch-size 32 --lr 2e-3 --loss $L --workers $([ $L = bce ] && echo ${WB:-7} || echo ${WD:-7}) --eval-every 2000 --log-every 200 --ckpt-every 2000 --schedule time > /tmp/runs_$L.log 2>&1 &
done
mkdir -p /tmp/runs
wait
for L in bce bce_dice; do
  mkdir -p $OUT/$L
  cp /tmp/runs/$L/checkpoints/latest.pt /tmp/runs/$L/hairseg_best.pt /tmp/runs/$L/log.csv $OUT/$L/ 
  tail -3 /tmp/runs_$L.log
done
cat /tmp/runs/*/val.json | grep -A3 '"figaro1k"\|"lfw"\|best_val'
cat /tmp/runs_bce.log /tmp/runs_bce_dice.log > $OUT/stdout.log
