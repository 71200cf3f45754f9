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
flat (60 % contrast), vivid (160 % saturation). Needs pillow.
"""

import argparse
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


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("photos", help="folder of the photos (as the landmark file names them)")
    ap.add_argument("out", help="folder for the variants, one subfolder each")
    args = ap.parse_args()
    names = sorted(n for n in os.listdir(args.photos) if n.lower().endswith((".jpg", ".jpeg", ".png")))
    if not names:
        raise SystemExit(f"{args.photos}: no .jpg, .jpeg or .png files")
    for variant, change in VARIANTS.items():
        folder = os.path.join(args.out, variant)
        os.makedirs(folder, exist_ok=True)
        for name in names:
            im = ImageOps.exif_transpose(Image.open(os.path.join(args.photos, name))).convert("RGB")
            # Under the photo's own name, so that the landmark file finds it.
            path = os.path.join(folder, name)
            tmp = path + ".tmp"
            change(im).save(tmp, format="PNG" if name.lower().endswith(".png") else "JPEG", quality=95)
            os.replace(tmp, path)
    print(f"{len(VARIANTS)} variants of {len(names)} photos in {args.out}: {', '.join(VARIANTS)}")


if __name__ == "__main__":
    main()
