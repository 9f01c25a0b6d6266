#!/usr/bin/env bash
# Trains the victim detector (YOLOv8n from yolov8n.yaml, no pretrained weights) on frames
# rendered by `sar dataset`, exports it to NCNN and writes its evaluation on a
# held-out set rendered from worlds it never saw. Not part of CI (about an hour on 2 cores).
#
#   tools/train-detector.sh [OUT_DIR]      # default models/yolov8n-sar
#
# Victims are small (about 16 x 8 px in a 640 x 480 frame from 40 m), so the detector runs
# on the whole frame at 640. It is trained on 320 x 320 tiles of frames at full resolution
# (victims at the size the 640 input shows them, a quarter of the cost per image) and
# tested on whole frames at 640, as it is used.
#
# The training tiles are mostly `--varied` (a random look, sun, clothes and camera per
# image: the detector must learn people, not this renderer's palette), some in the
# simulator's own look, plus negatives with no person seen from above: the camera's test
# pattern and real photographs shipped inside Python packages (scikit-image's sample
# images, matplotlib's), cut into tiles at random scales. Held out for the false-positive
# figure: Ultralytics' own street photos (bus.jpg, zidane.jpg), matplotlib's portrait and
# test-pattern frames the training never saw.
#
# Knobs (environment): EPOCHS (30), TILE (320), IMGSZ (export and test size, 640),
# PER_WORLD (140 training tiles per world, 100 varied and 40 plain), WORKDIR (scratch,
# default /tmp/sar-train), INIT_WEIGHTS (a .pt to continue from, e.g. the committed
# $OUT/weights.pt: training resumes across sessions that way; default: none, train from
# MODEL_YAML), MODEL_YAML (yolov8n.yaml; `tiny` for a very small one), NAMES (class names for the classes 0 and 1,
# default person_lying,person_standing: a detector with other names uses the same data),
# NEGATIVES (photo tiles, 300). For a fine-tuning stage on top of INIT_WEIGHTS: RENDER_SEED
# (0; added to every training tile's seed, so a stage sees new images of the same worlds),
# OPTIMIZER (auto: Ultralytics picks AdamW at about 0.0017 for runs this short, ignoring
# LR0), LR0 (0.01, used with an explicit OPTIMIZER), WARMUP (3 epochs), CLOSE_MOSAIC (the
# last 10 epochs without mosaic).
# Needs: pip install ultralytics onnx onnxslim pnnx ncnn scikit-image (ncnn: its export step; CPU is enough; nothing
# is fetched from a hub).
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-models/yolov8n-sar}"
epochs="${EPOCHS:-30}"; tile="${TILE:-320}"; imgsz="${IMGSZ:-640}"; per_world="${PER_WORLD:-140}"; init="${INIT_WEIGHTS:-}"
model_yaml="${MODEL_YAML:-yolov8n.yaml}"; names="${NAMES:-person_lying,person_standing}"; negatives="${NEGATIVES:-300}"
render_seed="${RENDER_SEED:-0}"
work="${WORKDIR:-/tmp/sar-train}"
export YOLO_OFFLINE=1 YOLO_AUTOINSTALL=False YOLO_CONFIG_DIR="$work/yolo-config"
mkdir -p "$work" "$YOLO_CONFIG_DIR"

cargo build --release -p sar-cli --quiet
sar=./target/release/sar
# Training worlds: the paper scenario's own (seed 7) and six others; validation and test
# each on a world of its own.
train_worlds=(7 101 102 103 104 105 106)
varied_n=$(( per_world * 5 / 7 )); plain_n=$(( per_world - varied_n ))
rm -rf "$work/data"
for w in "${train_worlds[@]}"; do
    echo "rendering world $w: $varied_n varied and $plain_n plain tiles"
    "$sar" dataset --out "$work/data/train-$w" --n "$varied_n" --seed "$((w + render_seed))" --world-seed "$w" --crop "$tile" --varied >/dev/null
    "$sar" dataset --out "$work/data/train-$w-plain" --n "$plain_n" --seed "$((w + 5000 + render_seed))" --world-seed "$w" --crop "$tile" >/dev/null
done
"$sar" dataset --out "$work/data/train-pattern" --pattern 60 --seed "$((11 + render_seed))" >/dev/null
"$sar" dataset --out "$work/data/val" --n 80 --seed 201 --world-seed 201 --crop "$tile" >/dev/null
"$sar" dataset --out "$work/data/test" --n 80 --seed 301 --world-seed 301 >/dev/null
"$sar" dataset --out "$work/data/negatives-test" --pattern 20 --seed 99 >/dev/null

python3 - "$work" "$out" "$epochs" "$tile" "$imgsz" "$init" "$model_yaml" "$names" "$negatives" "$render_seed" "${train_worlds[@]}" <<'PY'
import json, shutil, sys, time, pathlib, random, os
work, out, epochs, tile, imgsz, init, model_yaml, names, negatives, render_seed, *worlds = sys.argv[1:]
work, out, epochs, tile, imgsz = pathlib.Path(work), pathlib.Path(out), int(epochs), int(tile), int(imgsz)
names = dict(enumerate(names.split(",")))
assert len(names) == 2, "NAMES: two class names, for lying and standing people"

# Negatives: real photographs with no person seen from above, from the packages installed.
import numpy as np
from PIL import Image
import skimage.data, matplotlib, ultralytics
def photos():
    for name in ("astronaut brick camera cat chelsea coffee coins colorwheel grass gravel horse "
                 "hubble_deep_field immunohistochemistry logo moon page retina rocket checkerboard "
                 "clock text cell").split():
        yield name, getattr(skimage.data, name)()
    mpl = pathlib.Path(matplotlib.__file__).parent / "mpl-data" / "sample_data"
    for f in ("Minduka_Present_Blue_Pack.png", "logo2.png"):
        yield f, np.asarray(Image.open(mpl / f))
def rgb(a):
    a = np.asarray(a)
    a = a.astype(np.float32) if a.dtype == bool else a
    if a.dtype != np.uint8:
        a = (255 * (a - a.min()) / max(1e-9, float(a.max() - a.min()))).astype(np.uint8)
    if a.ndim == 2:
        a = np.stack([a] * 3, -1)
    return Image.fromarray(a[..., :3])
rng = random.Random(5)
neg = work / "data" / "train-photos"
(neg / "images").mkdir(parents=True); (neg / "labels").mkdir()
sources = [(n, rgb(a)) for n, a in photos()]
for k in range(int(negatives)):
    name, im = sources[k % len(sources)]
    s = rng.uniform(0.3, 1.5)
    im = im.resize((max(tile, int(im.width * s)), max(tile, int(im.height * s))))
    x, y = rng.randint(0, im.width - tile), rng.randint(0, im.height - tile)
    t = im.crop((x, y, x + tile, y + tile))
    if rng.random() < 0.5:
        t = t.transpose(Image.FLIP_LEFT_RIGHT)
    t.save(neg / "images" / f"{name.split('.')[0]}-{k:04}.png")
    (neg / "labels" / f"{name.split('.')[0]}-{k:04}.txt").write_text("")
held = work / "data" / "negatives-test" / "images"
assets = pathlib.Path(ultralytics.__file__).parent / "assets"
for f in (assets / "bus.jpg", assets / "zidane.jpg",
          pathlib.Path(matplotlib.__file__).parent / "mpl-data" / "sample_data" / "grace_hopper.jpg"):
    shutil.copy(f, held / f.name)

data = work / "data" / "sar.yaml"
train_dirs = sorted(p.name for p in (work / "data").glob("train-*"))
data.write_text(
    f"path: {work / 'data'}\n"
    + "train:\n" + "".join(f"  - {d}/images\n" for d in train_dirs)
    + "val: val/images\ntest: test/images\nnames:\n"
    + "".join(f"  {k}: {v}\n" for k, v in names.items()))
from ultralytics import YOLO
import ultralytics
if model_yaml == "tiny":
    # A very small YOLOv8 (an eighth of the n width) from the installed package's own
    # architecture file: for tests of a second model, not for flying.
    from ultralytics.utils import YAML
    cfg = YAML.load(pathlib.Path(ultralytics.__file__).parent / "cfg" / "models" / "v8" / "yolov8.yaml")
    cfg["scales"] = {"n": [0.33, 0.0625, 1024]}
    model_yaml = str(work / "yolov8n-tiny.yaml")
    YAML.save(model_yaml, cfg)
# The fine-tuning knobs, read once: passed to the training and written into metrics.json.
schedule = {"optimizer": os.environ.get("OPTIMIZER", "auto"), "lr0": float(os.environ.get("LR0", "0.01")),
            "warmup_epochs": float(os.environ.get("WARMUP", "3")),
            "close_mosaic": int(os.environ.get("CLOSE_MOSAIC", "10"))}
t0 = time.time()
model = YOLO(init or model_yaml)
model.train(data=str(data), epochs=epochs, imgsz=tile, batch=16, amp=False, plots=False,
            workers=0, device="cpu", project=str(work / "runs"), name="train", exist_ok=True,
            pretrained=bool(init), seed=0, deterministic=True, verbose=False, **schedule)
train_s = time.time() - t0
best = work / "runs" / "train" / "weights" / "best.pt"
model = YOLO(str(best))
metrics = {}
# False positives a frame on the held-out negatives (no person seen from above in any).
negs = sorted(held.glob("*"))
fp = [len(r.boxes) for r in model.predict([str(p) for p in negs], imgsz=imgsz, conf=0.25, device="cpu", verbose=False)]
metrics["negatives"] = {"images": len(negs), "false_positives_per_image": round(sum(fp) / len(negs), 3),
                        "per_image": {p.name: n for p, n in zip(negs, fp)}}
for split, size in (("val", tile), ("test", imgsz)):
    m = model.val(data=str(data), split=split, imgsz=size, batch=16, plots=False, device="cpu",
                  project=str(work / "runs"), name=f"val-{split}", exist_ok=True, verbose=False)
    metrics[split] = {"mAP50": round(float(m.box.map50), 4), "mAP50-95": round(float(m.box.map), 4),
                      "precision": round(float(m.box.mp), 4), "recall": round(float(m.box.mr), 4)}
exported = pathlib.Path(model.export(format="ncnn", imgsz=imgsz, half=False, device="cpu"))
out.mkdir(parents=True, exist_ok=True)
for f in ("model.ncnn.param", "model.ncnn.bin", "metadata.yaml"):
    shutil.copy(exported / f, out / f)
# The PyTorch weights, so a later session continues training (INIT_WEIGHTS=$OUT/weights.pt).
shutil.copy(best, out / "weights.pt")
(out / "metrics.json").write_text(json.dumps({
    "ultralytics": ultralytics.__version__, "imgsz": imgsz, "train_tile": tile, "epochs": epochs,
    "train_worlds": [int(w) for w in worlds], "init_weights": init or model_yaml, "val_world": 201, "test_world": 301,
    "names": names, "train_images": sum(1 for _ in (work / "data").glob("train-*/images/*.png")),
    "train_negatives": sum(1 for _ in (work / "data").glob("train-p*/images/*.png")),
    "train_seconds": round(train_s), "render_seed": int(render_seed), **schedule,
    "metrics": metrics}, indent=2) + "\n")
print(json.dumps(metrics, indent=2))
PY
echo "model written to $out (see $out/metrics.json; update $out/MODEL_CARD.md)"
