#!/usr/bin/env python3
"""Stores Ultralytics' own predictions of the committed model on a few held-out frames,
for the test that checks the Rust decode against them (tests/tests/system/inference.rs).

    python3 tools/make-inference-fixture.py [MODEL_DIR] [FRAMES_DIR]

MODEL_DIR defaults to models/yolov8n-sar; FRAMES_DIR to a set rendered with
`sar dataset --world-seed 301 --seed 302` (the held-out world). Needs the
`ultralytics` and `ncnn` PyPI packages; Ultralytics runs the NCNN files itself, with the
same score threshold (0.25) and NMS IoU (0.45) as the service's defaults.
"""
import json, os, pathlib, shutil, subprocess, sys, tempfile

root = pathlib.Path(__file__).resolve().parent.parent
model_dir = pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else root / "models/yolov8n-sar"
out = root / "tests/fixtures/ultralytics"
os.environ.setdefault("YOLO_OFFLINE", "1")
os.environ.setdefault("YOLO_AUTOINSTALL", "False")
os.environ.setdefault("YOLO_CONFIG_DIR", tempfile.mkdtemp())

with tempfile.TemporaryDirectory() as tmp:
    tmp = pathlib.Path(tmp)
    if len(sys.argv) > 2:
        frames = pathlib.Path(sys.argv[2])
    else:
        frames = tmp / "frames"
        subprocess.run([str(root / "target/release/sar-camera"), "dataset", "--out", str(frames),
                        "--n", "40", "--seed", "302", "--world-seed", "301"], check=True)
    # Ultralytics picks the NCNN backend by the folder's name.
    ncnn_dir = tmp / "sar_ncnn_model"
    shutil.copytree(model_dir, ncnn_dir)
    from ultralytics import YOLO
    import ultralytics
    import yaml
    imgsz = yaml.safe_load((model_dir / "metadata.yaml").read_text())["imgsz"]  # [h, w]
    model = YOLO(str(ncnn_dir), task="detect")
    # The frames with the most boxes (both classes if any), six of them.
    results = [(img, model.predict(str(img), imgsz=imgsz, conf=0.25, iou=0.45, verbose=False)[0])
               for img in sorted((frames / "images").glob("*.png"))]
    results.sort(key=lambda ir: (-len(set(ir[1].boxes.cls.tolist())), -len(ir[1].boxes), ir[0].name))
    chosen = sorted([ir for ir in results if len(ir[1].boxes)][:6], key=lambda ir: ir[0].name)
    if not chosen:
        sys.exit("no frame with a detection: is the model trained?")
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.png"):
        old.unlink()
    images = []
    for img, r in chosen:
        shutil.copy(img, out / img.name)
        dets = [{"class": r.names[int(c)], "score": round(float(s), 4),
                 "box": [round(float(x), 2) for x in b]}
                for b, s, c in zip(r.boxes.xyxy.tolist(), r.boxes.conf.tolist(), r.boxes.cls.tolist())]
        images.append({"path": img.name, "detections": dets})
    (out / "expected.json").write_text(json.dumps(
        {"made_by": f"ultralytics {ultralytics.__version__} predict (NCNN backend), imgsz {imgsz}, conf 0.25, iou 0.45",
         "images": images}, indent=1) + "\n")
    print(f"wrote {len(images)} frames to {out}")
