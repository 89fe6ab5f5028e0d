"""A video source: a camera index, a video file, a stream URL (anything cv2.VideoCapture opens),
or a folder of photos, read in name order (the layout `capture` writes, or any folder of images)."""

from pathlib import Path

import cv2
import numpy as np

from daqn.data.photos import IMAGE_SUFFIXES


class PhotoFolder:
    """The photos below a folder as frames, with VideoCapture's read/release."""

    def __init__(self, folder: Path):
        self.files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
        if not self.files:
            raise SystemExit(f"folder {folder} holds no photos ({', '.join(IMAGE_SUFFIXES)})")
        self.position = 0

    def read(self) -> tuple[bool, np.ndarray]:
        while self.position < len(self.files):
            path = self.files[self.position]
            self.position += 1
            frame = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if frame is not None:
                return True, frame
            print(f"skipped {path}: not a readable image", flush=True)
        return False, np.empty((0, 0, 3), np.uint8)

    def release(self) -> None:
        self.position = len(self.files)


def open_source(source: str) -> cv2.VideoCapture | PhotoFolder:
    if Path(source).is_dir():
        return PhotoFolder(Path(source))
    capture = cv2.VideoCapture(int(source) if source.isdigit() else source)
    if not capture.isOpened():
        raise SystemExit(
            f"cannot open video source {source!r} (a camera index, a video file, a stream URL or a folder of photos)"
        )
    return capture
