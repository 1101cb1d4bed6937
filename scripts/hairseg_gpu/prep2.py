"""Pick the run to continue from a call-1 result folder (argv[1]) and stage it in resume/."""
import csv, math, shutil, sys
from pathlib import Path
src = Path(sys.argv[1])
val = {}
for L in ("bce", "bce_dice"):
    f = src / L / "log.csv"
    if not f.is_file():
        continue
    rows = [r for r in csv.DictReader(open(f)) if not math.isnan(float(r["val_iou"]))]
    val[L] = {int(r["step"]): float(r["val_iou"]) for r in rows}
    print(L, sorted(val[L].items())[-4:])
common = sorted(set(val.get("bce", {})) & set(val.get("bce_dice", {})))
pick = "bce_dice"
if common:
    s = common[-1]
    print("common step", s, "bce", val["bce"][s], "bce_dice", val["bce_dice"][s])
    if val["bce"][s] > val["bce_dice"][s] + 0.005:
        pick = "bce"
print("PICK", pick)
dst = Path(__file__).parent / "resume" / pick
dst.mkdir(parents=True, exist_ok=True)
for n in ("latest.pt", "log.csv"):
    shutil.copy(src / pick / n, dst / n)
(Path(__file__).parent / "PICK").write_text(pick)
