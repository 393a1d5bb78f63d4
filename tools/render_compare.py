#!/usr/bin/env python3
"""Renders the files of one frame (VDB, mesh, particles) with tools/render.py and says whether
they show the same scene at the same time, as JSON (one record per file after the first).

    tools/render_compare.py REFERENCE OTHER... [--size 480x270] [--samples 4] [--keep DIR]

Each file is rendered with the same camera (render.py frames the simulation box the files
name). Per OTHER against REFERENCE: the liquid's pixels (the liquid material's blue dominating)
and the obstacles' (its grey), their overlap (intersection over union), how much of OTHER's
liquid lies on REFERENCE's (containment: a particle file of EXNB-FLIP holds only its dynamic
region, so it is inside the liquid, not the whole of it), and how far apart the centroids are in
pixels. `--keep DIR` keeps the pictures (BMP). Standard library only; Blender as render.py needs.
"""

import json
import os
import struct
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))


def read_bmp(path):
    """Width, height and (r, g, b) pixels of an uncompressed 24- or 32-bit BMP."""
    d = open(path, "rb").read()
    if d[:2] != b"BM":
        sys.exit(f"tools/render_compare.py: {path}: not a BMP picture")
    off = struct.unpack_from("<I", d, 10)[0]
    w, h = struct.unpack_from("<ii", d, 18)
    bpp = struct.unpack_from("<H", d, 28)[0] // 8
    row = (w * bpp + 3) // 4 * 4
    px = []
    for y in range(abs(h)):
        for x in range(w):
            o = off + y * row + x * bpp
            px.append((d[o + 2], d[o + 1], d[o]))
    return w, abs(h), px


def masks(px):
    """The liquid's pixels (render.py's blue) and the obstacles' (its grey stone)."""
    liquid = [b > r + 40 and b > g + 10 for r, g, b in px]
    stone = [abs(r - g) < 14 and abs(g - b) < 16 and 70 < r < 190 and not l
             for (r, g, b), l in zip(px, liquid)]
    return liquid, stone


def centroid(mask, w):
    n = sum(mask)
    if not n:
        return None
    xs = sum(i % w for i, m in enumerate(mask) if m)
    ys = sum(i // w for i, m in enumerate(mask) if m)
    return (xs / n, ys / n)


def compare(a, b, w):
    both = sum(1 for x, y in zip(a, b) if x and y)
    either = sum(1 for x, y in zip(a, b) if x or y)
    ca, cb = centroid(a, w), centroid(b, w)
    return {
        "pixels": sum(b),
        "iou": both / either if either else None,
        "contained": both / sum(b) if sum(b) else None,
        "centroid_shift_px": [cb[0] - ca[0], cb[1] - ca[1]] if ca and cb else None,
    }


def render(frame, out, size, samples):
    cmd = [sys.executable, os.path.join(HERE, "render.py"), frame, "-o", out,
           "--size", size, "--samples", str(samples)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"tools/render_compare.py: rendering {frame} failed:\n{r.stderr}")


def main():
    args = sys.argv[1:]
    opts = {"--size": "480x270", "--samples": "4", "--keep": None}
    files = []
    while args:
        a = args.pop(0)
        if a in opts:
            if not args:
                sys.exit(f"tools/render_compare.py: {a} needs a value")
            opts[a] = args.pop(0)
        elif a in ("-h", "--help"):
            print(__doc__)
            return
        else:
            files.append(a)
    if len(files) < 2:
        sys.exit("usage: tools/render_compare.py REFERENCE OTHER... [--size WxH] [--samples N] [--keep DIR]")
    keep = opts["--keep"]
    with tempfile.TemporaryDirectory(prefix="exnb-compare-") as tmp:
        where = keep or tmp
        os.makedirs(where, exist_ok=True)
        pictures = []
        for f in files:
            out = os.path.join(where, os.path.basename(f) + ".bmp")
            render(f, out, opts["--size"], int(opts["--samples"]))
            w, _, px = read_bmp(out)
            pictures.append((w, masks(px)))
        w, (ref_liquid, ref_stone) = pictures[0]
        for f, (_, (liquid, stone)) in zip(files[1:], pictures[1:]):
            record = {"reference": files[0], "file": f,
                      "liquid": compare(ref_liquid, liquid, w),
                      "obstacles": compare(ref_stone, stone, w)}
            print(json.dumps(record))


if __name__ == "__main__":
    main()
