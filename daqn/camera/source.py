"""A video source: a camera index, a video file or a stream URL (anything cv2.VideoCapture opens)."""

import cv2


def open_source(source: str) -> cv2.VideoCapture:
    capture = cv2.VideoCapture(int(source) if source.isdigit() else source)
    if not capture.isOpened():
        raise SystemExit(f"cannot open video source {source!r} (a camera index, a video file or a stream URL)")
    return capture
