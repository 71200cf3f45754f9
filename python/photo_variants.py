"""Writes altered copies of a folder of photos, to see what of a photo's look the model depends on.

Each variant is a subfolder of OUT with every JPEG or PNG of PHOTOS under its own name, so that
`i2uv eval-photos --photos OUT/VARIANT` scores it against the same landmark file:

    python3 python/photo_variants.py docs/samples/photos /tmp/variants
    for v in gray lowres dark flat vivid; do
        ./target/release/i2uv eval-photos --weights W \\
            --landmarks docs/samples/photos/mediapipe_landmarks.json --photos /tmp/variants/$v
    done

The variants change the look and nothing of the geometry, so MediaPipe's landmarks stay valid:
gray (no colour), lowres (a third of the resolution, scaled back), dark (60 % brightness),
flat (60 % contrast), vivid (160 % saturation).

With `--landmarks FILE`, two more variants move the photo's edges instead: each photo is padded
by 300 pixels on every side, with its edge pixels repeated (pad-edge) or its mean colour
(pad-mean), and the folder gets its own landmark file, shifted to match. Where a hand's crop runs
past the photo's edge, `infer` samples zeros there; these show what another fill would give:

    ./target/release/i2uv eval-photos --weights W --landmarks /tmp/variants/pad-edge/mediapipe_landmarks.json

Needs pillow (and numpy for the padded variants).
"""

import argparse
import json
import os

from PIL import Image, ImageEnhance, ImageOps

VARIANTS = {
    "gray": lambda im: ImageOps.grayscale(im).convert("RGB"),
    "lowres": lambda im: im.resize((max(1, im.width // 3), max(1, im.height // 3)), Image.BILINEAR).resize(
        im.size, Image.BILINEAR
    ),
    "dark": lambda im: ImageEnhance.Brightness(im).enhance(0.6),
    "flat": lambda im: ImageEnhance.Contrast(im).enhance(0.6),
    "vivid": lambda im: ImageEnhance.Color(im).enhance(1.6),
}

PAD = 300


def pad(im, fill):
    import numpy as np

    a = np.asarray(im)
    if fill == "edge":
        b = np.pad(a, ((PAD, PAD), (PAD, PAD), (0, 0)), mode="edge")
    else:
        b = np.empty((a.shape[0] + 2 * PAD, a.shape[1] + 2 * PAD, 3), dtype=a.dtype)
        b[:] = a.reshape(-1, 3).mean(0).round().astype(a.dtype)
        b[PAD : PAD + a.shape[0], PAD : PAD + a.shape[1]] = a
    return Image.fromarray(b)


def shifted_landmarks(landmarks):
    """The landmark file for photos padded by PAD on every side."""
    for image in landmarks["images"]:
        image["width"] += 2 * PAD
        image["height"] += 2 * PAD
        for hand in image["hands"]:
            hand["box"][0] += PAD
            hand["box"][1] += PAD
            hand["landmarks"] = [[x + PAD, y + PAD] for x, y in hand["landmarks"]]
    return landmarks


def save(im, path, name):
    tmp = path + ".tmp"
    im.save(tmp, format="PNG" if name.lower().endswith(".png") else "JPEG", quality=95)
    os.replace(tmp, path)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("photos", help="folder of the photos (as the landmark file names them)")
    ap.add_argument("out", help="folder for the variants, one subfolder each")
    ap.add_argument("--landmarks", help="the photos' landmark file: also write the padded variants")
    args = ap.parse_args()
    names = sorted(n for n in os.listdir(args.photos) if n.lower().endswith((".jpg", ".jpeg", ".png")))
    if not names:
        raise SystemExit(f"{args.photos}: no .jpg, .jpeg or .png files")
    variants = dict(VARIANTS)
    if args.landmarks:
        variants["pad-edge"] = lambda im: pad(im, "edge")
        variants["pad-mean"] = lambda im: pad(im, "mean")
        with open(args.landmarks) as f:
            shifted = shifted_landmarks(json.load(f))
    for variant, change in variants.items():
        folder = os.path.join(args.out, variant)
        os.makedirs(folder, exist_ok=True)
        for name in names:
            im = ImageOps.exif_transpose(Image.open(os.path.join(args.photos, name))).convert("RGB")
            # Under the photo's own name, so that the landmark file finds it.
            save(change(im), os.path.join(folder, name), name)
        if variant.startswith("pad-"):
            path = os.path.join(folder, "mediapipe_landmarks.json")
            with open(path + ".tmp", "w") as f:
                json.dump(shifted, f)
            os.replace(path + ".tmp", path)
    print(f"{len(variants)} variants of {len(names)} photos in {args.out}: {', '.join(variants)}")


if __name__ == "__main__":
    main()
