"""python -m daqn.camera capture --source 0 --out photos/     labelled photos into rock/ paper/ scissors/ background/
python -m daqn.camera play --model runs:/RUN_ID/MODEL --source 0   a trained policy picks its hand for every live frame

A source is a camera index, a video file, a stream URL (anything cv2.VideoCapture opens) or a folder of photos.
"""

import argparse
import sys

from daqn.data.classes import CLASSES
from daqn.errors import ConfigError


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(
        prog="python -m daqn.camera",
        description="The robot's camera side of the game.",
        epilog=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    commands = top.add_subparsers(dest="command", required=True)
    cap = commands.add_parser("capture", help="take labelled photos into the folder layout env.images.path reads")
    cap.add_argument("--source", default="0", help="camera index, video file or URL (default 0)")
    cap.add_argument("--out", required=True, help="folder to fill with one sub-folder per class")
    cap.add_argument("--classes", nargs="+", default=list(CLASSES), choices=CLASSES)
    cap.add_argument("--per-class", type=int, default=100)
    cap.add_argument("--countdown", type=int, default=3, help="seconds before each class starts")
    cap.add_argument("--interval", type=float, default=0.1, help="seconds between frames")
    ply = commands.add_parser("play", help="a trained policy picks its hand on live frames")
    ply.add_argument(
        "--model",
        required=True,
        help="an MLflow model URI (runs:/RUN_ID/NAME, e.g. NAME daqn-all-seed0; models:/ID), a DQN run id or a qnetwork.pt",
    )
    ply.add_argument("--source", default="0", help="camera index, video file, URL or a folder of photos (default 0)")
    ply.add_argument("--tracking-uri", default=None, help="MLflow store of the run (default: $MLFLOW_TRACKING_URI or mlruns/)")
    ply.add_argument("--save", default=None, help="write the frames with the chosen hand overlaid to this .avi")
    ply.add_argument("--max-frames", type=int, default=None)
    return top


def main(argv: list[str] | None = None) -> object:
    args = parser().parse_args(argv)
    # Here, not on import: --help and a bad flag answer without loading OpenCV, torch and MLflow.
    from daqn.camera.capture import capture
    from daqn.camera.play import play

    try:
        return {"capture": capture, "play": play}[args.command](args)
    except ConfigError as error:  # a bad source, or a model file refused (a planted payload never runs)
        print(f"error: {error}", file=sys.stderr, flush=True)
        sys.exit(2)


if __name__ == "__main__":
    main(sys.argv[1:])
