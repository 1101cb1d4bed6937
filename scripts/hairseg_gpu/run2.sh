#!/bin/bash
# call 2+: resume one run ($L) from resume/$L (checkpoints/latest.pt + log.csv), time-boxed
set -o pipefail
export PYTHONUNBUFFERED=1 PYTHONPATH=.
nvidia-smi --query-gpu=name --format=csv,noheader
TL=${TL:-430}; STEPS=${STEPS:-24000}; L=${L:-bce_dice}
mkdir -p /tmp/runs/$L/checkpoints
cp resume/$L/latest.pt /tmp/runs/$L/checkpoints/ && cp resume/$L/log.csv /tmp/runs/$L/ || exit 1
python3 -m nets.train_hairseg train --data data/train.npz --out /tmp/runs/$L --steps $STEPS --time-limit-s $TL \
    --batch-size 32 --lr 2e-3 --loss $L --workers 15 --eval-every 2000 --log-every 200 --ckpt-every 2000 --resume --schedule time > /tmp/runs_$L.log 2>&1
tail -3 /tmp/runs_$L.log
mkdir -p $OUT/$L
cp /tmp/runs/$L/checkpoints/latest.pt /tmp/runs/$L/hairseg_best.pt /tmp/runs/$L/hairseg.pt /tmp/runs/$L/log.csv /tmp/runs/$L/val.json $OUT/$L/
cp /tmp/runs_$L.log $OUT/stdout.log
