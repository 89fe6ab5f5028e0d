"""`capture`: grab labelled frames for each class in turn into OUT/<class>/, the layout env.images.path reads."""

import argparse
import time
from pathlib import Path

import cv2

from daqn.camera.source import open_source


def capture(args: argparse.Namespace) -> dict[str, int]:
    """`per_class` frames for each class in turn, after a countdown; returns the images per class folder."""
    source = open_source(args.source)
    counts = {}
    for name in args.classes:
        folder = Path(args.out) / name
        folder.mkdir(parents=True, exist_ok=True)
        for remaining in range(args.countdown, 0, -1):
            print(f"{name}: starting in {remaining}…", flush=True)
            time.sleep(1)
        saved = len(list(folder.glob("*.png")))
        for k in range(args.per_class):
            ok, frame = source.read()
            if not ok:
                raise SystemExit(f"the source ran out of frames after {k} {name} image(s)")
            cv2.imwrite(str(folder / f"{name}-{saved + k:05d}.png"), frame)
            time.sleep(args.interval)
        counts[name] = saved + args.per_class
        print(f"{name}: {counts[name]} image(s) in {folder}", flush=True)
    source.release()
    return counts
