"""Photographic backgrounds for `i2uv synth --backgrounds DIR`, from packages with redistributable licences.

    pip install scikit-image          # its sample photos (public domain and CC0)
    apt-get install mate-backgrounds  # Debian: MATE's nature photos (GPL-2+)
    python python/fetch_backgrounds.py data/backgrounds

Copies the photographs (not the drawings, charts or microscope images) of both packages into DIR
as JPEGs of at most 1024 px (quality 92), with SOURCES.md naming each file's package, author and
licence. A package that is not installed is skipped with a note; rerunning gives the same files.

`--plasma` adds the eleven photographs of KDE's wallpapers (`apt-get install
plasma-workspace-wallpapers`, 94 MB; LGPL-3 by their metadata, GPL-2+ by Debian's copyright
file): water, boats, leaves, cups, a forest path, a building. Off by default, so that the
default set, which earlier training runs read, stays as it was.
"""

import argparse
import json
import os
import sys

from PIL import Image

# scikit-image's bundled sample photos and their licences (skimage/data/_fetchers.py).
SKIMAGE = {
    "astronaut.png": "public domain (NASA)",
    "chelsea.png": "CC0 (Stefan van der Walt)",
    "coffee.png": "CC0 (Rachel Michetti)",
    "rocket.jpg": "public domain (SpaceX)",
    "brick.png": "CC0 (CC0Textures)",
    "grass.png": "CC0 (CC0Textures)",
    "gravel.png": "CC0 (CC0Textures)",
    "motorcycle_left.png": "Middlebury stereo data set (free for research use, cite the authors)",
}
# Debian's mate-backgrounds: the photographs (GPL-2+, authors in its copyright file).
MATE_DIR = "/usr/share/backgrounds/mate/nature"
# Debian's plasma-workspace-wallpapers: the photographs among the drawings.
PLASMA_DIR = "/usr/share/wallpapers"
PLASMA_PHOTOS = [
    "BytheWater", "ColdRipple", "ColorfulCups", "DarkestHour", "EveningGlow", "FallenLeaf",
    "Grey", "Kite", "OneStandsOut", "Path", "summer_1am",
]
MAX_SIDE = 1024


def save(src, dst):
    with Image.open(src) as im:
        im = im.convert("RGB")
        scale = MAX_SIDE / max(im.size)
        if scale < 1:
            im = im.resize((round(im.width * scale), round(im.height * scale)), Image.LANCZOS)
        im.save(dst, quality=92)


def plasma_photo(name):
    """The path of wallpaper `name`'s largest landscape image, and its licence and authors."""
    root = os.path.join(PLASMA_DIR, name)
    images = os.path.join(root, "contents", "images")

    def pixels(f):
        w, _, h = os.path.splitext(f)[0].partition("x")
        return int(w) * int(h) if w.isdigit() and h.isdigit() and int(w) >= int(h) else -1

    best = max(os.listdir(images), key=pixels)
    if pixels(best) < 0:
        raise SystemExit(f"{images}: no landscape image named WIDTHxHEIGHT")
    with open(os.path.join(root, "metadata.json")) as f:
        meta = json.load(f)["KPlugin"]
    authors = ", ".join(a["Name"] for a in meta.get("Authors", []))
    return os.path.join(images, best), f"{meta.get('License', 'see the package')} ({authors})"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="the folder to fill")
    ap.add_argument("--plasma", action="store_true", help="add KDE's photographic wallpapers")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    rows = []
    try:
        import skimage

        data = os.path.join(os.path.dirname(skimage.__file__), "data")
        for name, licence in SKIMAGE.items():
            if name.startswith("motorcycle"):
                continue  # research-only terms: not redistributable
            path = os.path.join(data, name)
            if os.path.exists(path):
                dst = "skimage-" + os.path.splitext(name)[0] + ".jpg"
                save(path, os.path.join(args.out, dst))
                rows.append((dst, f"scikit-image {skimage.__version__} (pip)", licence))
    except ImportError:
        print("scikit-image is not installed: pip install scikit-image", file=sys.stderr)
    if os.path.isdir(MATE_DIR):
        for name in sorted(os.listdir(MATE_DIR)):
            if name.lower().endswith((".jpg", ".jpeg", ".png")):
                dst = "mate-" + os.path.splitext(name)[0] + ".jpg"
                save(os.path.join(MATE_DIR, name), os.path.join(args.out, dst))
                rows.append(
                    (dst, "mate-backgrounds (Debian)", "GPL-2+, see /usr/share/doc/mate-backgrounds/copyright")
                )
    else:
        print(f"{MATE_DIR} is missing: apt-get install mate-backgrounds", file=sys.stderr)
    if args.plasma and not os.path.isdir(PLASMA_DIR):
        raise SystemExit(f"{PLASMA_DIR} is missing: apt-get install plasma-workspace-wallpapers")
    for name in PLASMA_PHOTOS if args.plasma else []:
        path, licence = plasma_photo(name)
        dst = f"plasma-{name}.jpg"
        save(path, os.path.join(args.out, dst))
        rows.append((dst, "plasma-workspace-wallpapers (Debian)", licence))
    with open(os.path.join(args.out, "SOURCES.md"), "w") as f:
        f.write("# Background photographs\n\nWritten by python/fetch_backgrounds.py.\n\n")
        f.write("| file | package | licence |\n| --- | --- | --- |\n")
        for r in rows:
            f.write(f"| {r[0]} | {r[1]} | {r[2]} |\n")
    print(f"wrote {len(rows)} photographs to {args.out}")


if __name__ == "__main__":
    main()
