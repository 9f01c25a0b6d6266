#!/usr/bin/env bash
# Trains the victim detector (YOLOv8n from yolov8n.yaml, no pretrained weights) on frames
# rendered by `sar-camera dataset`, exports it to NCNN and writes its evaluation on a
# held-out set rendered from worlds it never saw. Not part of CI (about an hour on 2 cores).
#
#   tools/train-detector.sh [OUT_DIR]      # default models/yolov8n-sar
#
# Victims are small (about 16 x 8 px in a 640 x 480 frame from 40 m), so the detector runs
# on the whole frame at 640. It is trained on 320 x 320 tiles of frames at full resolution
# (victims at the size the 640 input shows them, a quarter of the cost per image) and
# tested on whole frames at 640, as it is used.
#
# Knobs (environment): EPOCHS (35), TILE (320), IMGSZ (export and test size, 640),
# PER_WORLD (200 training tiles per world), WORKDIR (scratch, default /tmp/sar-train),
# INIT_WEIGHTS (a .pt of an earlier run of this script to continue from; default: none,
# train from yolov8n.yaml).
# Needs: pip install ultralytics onnx onnxslim pnnx (CPU is enough; nothing is fetched from a hub).
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-models/yolov8n-sar}"
epochs="${EPOCHS:-35}"; tile="${TILE:-320}"; imgsz="${IMGSZ:-640}"; per_world="${PER_WORLD:-200}"; init="${INIT_WEIGHTS:-}"
work="${WORKDIR:-/tmp/sar-train}"
export YOLO_OFFLINE=1 YOLO_AUTOINSTALL=False YOLO_CONFIG_DIR="$work/yolo-config"
mkdir -p "$work" "$YOLO_CONFIG_DIR"

cargo build --release -p sar-camera --quiet
cam=./target/release/sar-camera
# Training worlds: the paper scenario's own (seed 7) and three others; validation and test
# each on a world of its own.
train_worlds=(7 101 102 103)
rm -rf "$work/data"
for w in "${train_worlds[@]}"; do
    "$cam" dataset --out "$work/data/train-$w" --n "$per_world" --seed "$w" --world-seed "$w" --crop "$tile"
done
"$cam" dataset --out "$work/data/val" --n 80 --seed 201 --world-seed 201 --crop "$tile"
"$cam" dataset --out "$work/data/test" --n 80 --seed 301 --world-seed 301

python3 - "$work" "$out" "$epochs" "$tile" "$imgsz" "$init" "${train_worlds[@]}" <<'PY'
import json, shutil, sys, time, pathlib
work, out, epochs, tile, imgsz, init, *worlds = sys.argv[1:]
work, out, epochs, tile, imgsz = pathlib.Path(work), pathlib.Path(out), int(epochs), int(tile), int(imgsz)
names = {0: "person_lying", 1: "person_standing"}
data = work / "data" / "sar.yaml"
data.write_text(
    f"path: {work / 'data'}\n"
    + "train:\n" + "".join(f"  - train-{w}/images\n" for w in worlds)
    + "val: val/images\ntest: test/images\nnames:\n"
    + "".join(f"  {k}: {v}\n" for k, v in names.items()))
from ultralytics import YOLO
import ultralytics
t0 = time.time()
model = YOLO(init or "yolov8n.yaml")
model.train(data=str(data), epochs=epochs, imgsz=tile, batch=16, amp=False, plots=False,
            workers=0, device="cpu", project=str(work / "runs"), name="train", exist_ok=True,
            pretrained=bool(init), seed=0, deterministic=True, verbose=False)
train_s = time.time() - t0
best = work / "runs" / "train" / "weights" / "best.pt"
model = YOLO(str(best))
metrics = {}
for split, size in (("val", tile), ("test", imgsz)):
    m = model.val(data=str(data), split=split, imgsz=size, batch=16, plots=False, device="cpu",
                  project=str(work / "runs"), name=f"val-{split}", exist_ok=True, verbose=False)
    metrics[split] = {"mAP50": round(float(m.box.map50), 4), "mAP50-95": round(float(m.box.map), 4),
                      "precision": round(float(m.box.mp), 4), "recall": round(float(m.box.mr), 4)}
exported = pathlib.Path(model.export(format="ncnn", imgsz=imgsz, half=False, device="cpu"))
out.mkdir(parents=True, exist_ok=True)
for f in ("model.ncnn.param", "model.ncnn.bin", "metadata.yaml"):
    shutil.copy(exported / f, out / f)
(out / "metrics.json").write_text(json.dumps({
    "ultralytics": ultralytics.__version__, "imgsz": imgsz, "train_tile": tile, "epochs": epochs,
    "train_worlds": [int(w) for w in worlds], "init_weights": init or "yolov8n.yaml", "val_world": 201, "test_world": 301,
    "train_images": sum(1 for _ in (work / "data").glob("train-*/images/*.png")),
    "train_seconds": round(train_s), "metrics": metrics}, indent=2) + "\n")
print(json.dumps(metrics, indent=2))
PY
echo "model written to $out (see $out/metrics.json; update $out/MODEL_CARD.md)"
