"""`play`: for every frame of a source, the trained policy's hand and the decision latency."""

import argparse
import time

import cv2
import numpy as np
import torch

from daqn.camera.source import open_source
from daqn.data.classes import HANDS
from daqn.data.photos import square_rgb
from daqn.policy.mlflow_model import fetch_policy


def overlay(frame: np.ndarray, text: str) -> None:
    """`text` in the frame's top-left corner, scaled to fit its width (a 120-px camera crop too)."""
    width = frame.shape[1]
    scale, thickness = 0.7, 2
    (text_width, text_height), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thickness)
    if text_width > width - 8:
        scale *= (width - 8) / text_width
        thickness = 1
        text_height = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thickness)[0][1]
    cv2.putText(frame, text, (4, 4 + text_height), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 255, 0), thickness)


@torch.no_grad()
def play(args: argparse.Namespace) -> list[tuple[str, float]]:
    """The chosen hand and latency per frame, printed as they come; optionally an annotated video."""
    qnet = fetch_policy(args.model, args.tracking_uri)
    size = qnet.obs_shape[0]
    source = open_source(args.source)
    writer = None
    decisions: list[tuple[str, float]] = []
    while args.max_frames is None or len(decisions) < args.max_frames:
        ok, frame = source.read()
        if not ok:
            break
        start = time.perf_counter()
        obs = torch.from_numpy(square_rgb(frame, size)).unsqueeze(0)
        hand = HANDS[int(qnet(obs).argmax(dim=1))]
        latency_ms = (time.perf_counter() - start) * 1000
        decisions.append((hand, latency_ms))
        print(f"frame {len(decisions)}: robot plays {hand} ({latency_ms:.2f} ms)", flush=True)
        if args.save:
            overlay(frame, f"{hand} {latency_ms:.1f} ms")
            if writer is None:
                h, w = frame.shape[:2]
                writer = cv2.VideoWriter(args.save, cv2.VideoWriter.fourcc(*"MJPG"), 10, (w, h))
            writer.write(frame)
    source.release()
    if writer is not None:
        writer.release()
    if decisions:
        latencies = np.array([d[1] for d in decisions])
        print(f"{len(decisions)} frames, median decision latency {np.median(latencies):.2f} ms", flush=True)
    return decisions
