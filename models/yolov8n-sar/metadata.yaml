description: Ultralytics YOLOv8n model trained on /tmp/sar-train/data/sar.yaml
author: Ultralytics
date: '2026-12-17T23:27:20.286761+00:00'
version: 8.4.190
license: AGPL-3.0 License (https://ultralytics.com/license)
docs: https://docs.ultralytics.com
stride: 32
task: detect
head: Detect
batch: 1
imgsz:
- 480
- 640
names:
  0: person_lying
  1: person_standing
args:
  batch: 1
  quantize: null
channels: 3
end2end: false
