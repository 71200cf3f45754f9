"""MediaPipe Hands' 2D landmarks for a folder of photos, as one JSON file (the reference `i2uv eval-photos` reads).

    pip install -r python/requirements-mediapipe.txt
    python python/mediapipe_landmarks.py docs/samples/photos \
        --out docs/samples/photos/mediapipe_landmarks.json

For every .jpg/.jpeg/.png in the folder (sorted by name; EXIF orientation applied, as `i2uv`
loads photos), every hand MediaPipe finds (`static_image_mode=True`, up to --max-hands):

- `landmarks`: the 21 landmarks in image pixels, pixel centres at integers (MediaPipe's
  normalised x, y times the width and height, minus 0.5). MediaPipe's order is FreiHAND's
  (wrist; thumb CMC, MCP, IP, tip; index MCP … tip; middle; ring; little).
- `side`: the real side, `right` or `left`. MediaPipe's handedness classifier assumes a mirrored
  (selfie) image, so on an ordinary photo its "Left" is a right hand: the label is swapped.
  `mediapipe_label` keeps MediaPipe's own label.
- `score`: the handedness score; `detection` is the hand's order in MediaPipe's output.
- `box`: `[x, y, w, h]`, the bounding box of the landmarks in pixels.

Coordinates are rounded to 0.01 px and the box is computed from the rounded landmarks, so a
reader can recompute it exactly. The file is written atomically; rerunning gives the same bytes.
"""

import argparse
import json
import os
import sys

import numpy as np
from PIL import Image, ImageOps

EXTENSIONS = (".jpg", ".jpeg", ".png")
# MediaPipe labels a mirrored image: its "Left" is the real right hand.
REAL_SIDE = {"Left": "right", "Right": "left"}


def load_rgb(path):
    with Image.open(path) as im:
        return np.asarray(ImageOps.exif_transpose(im).convert("RGB"))


def hands_of(detector, rgb):
    h, w = rgb.shape[:2]
    result = detector.process(rgb)
    hands = []
    for k, (lms, cls) in enumerate(
        zip(result.multi_hand_landmarks or [], result.multi_handedness or [])
    ):
        label = cls.classification[0].label
        pts = [[round(p.x * w - 0.5, 2), round(p.y * h - 0.5, 2)] for p in lms.landmark]
        xs, ys = [p[0] for p in pts], [p[1] for p in pts]
        x0, y0 = min(xs), min(ys)
        hands.append(
            {
                "detection": k,
                "side": REAL_SIDE[label],
                "mediapipe_label": label,
                "score": round(float(cls.classification[0].score), 4),
                "box": [x0, y0, round(max(xs) - x0, 2), round(max(ys) - y0, 2)],
                "landmarks": pts,
            }
        )
    return hands


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", help="folder of photos (.jpg, .jpeg, .png)")
    ap.add_argument("--out", required=True, help="the JSON file to write")
    ap.add_argument("--max-hands", type=int, default=4)
    ap.add_argument("--min-confidence", type=float, default=0.5)
    args = ap.parse_args()

    import mediapipe as mp

    names = sorted(f for f in os.listdir(args.folder) if f.lower().endswith(EXTENSIONS))
    if not names:
        sys.exit(f"{args.folder}: no .jpg, .jpeg or .png files")
    images = []
    with mp.solutions.hands.Hands(
        static_image_mode=True,
        max_num_hands=args.max_hands,
        min_detection_confidence=args.min_confidence,
    ) as detector:
        for name in names:
            rgb = load_rgb(os.path.join(args.folder, name))
            hands = hands_of(detector, rgb)
            print(f"{name}: {len(hands)} hand(s) " + " ".join(h["side"] for h in hands))
            images.append(
                {"image": name, "width": rgb.shape[1], "height": rgb.shape[0], "hands": hands}
            )
    doc = {
        "format": "i2uv-landmarks",
        "source": f"MediaPipe Hands {mp.__version__}, static_image_mode=True, "
        f"max_num_hands={args.max_hands}, min_detection_confidence={args.min_confidence}",
        "images": images,
    }
    tmp = args.out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
