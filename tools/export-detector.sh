#!/usr/bin/env bash
# Exports trained weights (e.g. the committed models/yolov8n-sar/weights.pt) to an NCNN
# export directory at an input size: square (`640`) or the camera's shape
# (`480,640` = height,width: a 640x480 frame goes in with no padding, a quarter less
# work than the 640 square). `sar bench inference --compare DIR` measures the result.
#
#   tools/export-detector.sh WEIGHTS SIZE OUT_DIR      # e.g. ... weights.pt 384,512 /tmp/sar-512x384
#
# Needs: pip install ultralytics pnnx ncnn (what tools/train-detector.sh needs).
set -euo pipefail
weights="$1"; size="$2"; out="$3"
work="$(mktemp -d)"; trap 'rm -rf "$work"' EXIT
export YOLO_OFFLINE=1 YOLO_AUTOINSTALL=False YOLO_CONFIG_DIR="$work/yolo-config"
python3 - "$weights" "$size" "$out" "$work" <<'PY'
import pathlib, shutil, sys
weights, size, out, work = sys.argv[1:]
imgsz = [int(s) for s in size.split(",")]
imgsz = imgsz[0] if len(imgsz) == 1 else imgsz
from ultralytics import YOLO
src = pathlib.Path(work) / "weights.pt"
shutil.copy(weights, src)
exported = pathlib.Path(YOLO(str(src)).export(format="ncnn", imgsz=imgsz, half=False, device="cpu", verbose=False))
out = pathlib.Path(out)
out.mkdir(parents=True, exist_ok=True)
for f in ("model.ncnn.param", "model.ncnn.bin", "metadata.yaml"):
    shutil.copy(exported / f, out / f)
print(f"exported {weights} at imgsz {imgsz} to {out}")
PY
