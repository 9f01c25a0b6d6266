"""Stands in for Raspberry Pi OS's `rpicam-vid --codec yuv420 -o -`: writes FRAMES raw
I420 frames of uniform grey to stdout (luma 16 + 20 * n, chroma 128) at the frame rate,
as a sensor delivers them, then exits, as the app does when the camera is unplugged.
Arguments: width height fps (as the camera service substitutes them into
camera.libcamera_command); wrong ones exit 3 without a frame."""

import sys
import time

FRAMES = 5


def main() -> int:
    width, height, fps = sys.argv[1:4]
    if (width, height, fps) != ("64", "48", "30"):
        print(f"fake rpicam-vid: unexpected arguments {sys.argv[1:]}", file=sys.stderr)
        return 3
    w, h = int(width), int(height)
    chroma = (w // 2) * (h // 2)
    out = sys.stdout.buffer
    for n in range(FRAMES):
        out.write(bytes([16 + 20 * n]) * (w * h) + bytes([128]) * (2 * chroma))
        out.flush()
        time.sleep(1 / float(fps))
    return 0


if __name__ == "__main__":
    sys.exit(main())
