"""Write a contact sheet of the RPS image set: one labelled row per class.

python -m daqn.sheet [--out contact_sheet.png] [--per-class 8] [config overrides …]
e.g.  python -m daqn.sheet +preset=rps_small      or      python -m daqn.sheet env.images.path=photos/
"""

import argparse
import sys
import time
from pathlib import Path

from hydra import compose, initialize_config_dir

from daqn import envs
from daqn.data import images

CONF = Path(__file__).resolve().parent.parent / "conf"


def main(argv: list[str]) -> Path:
    parser = argparse.ArgumentParser(prog="python -m daqn.sheet", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="contact_sheet.png")
    parser.add_argument("--per-class", type=int, default=8)
    parser.add_argument("overrides", nargs="*", help="config overrides, as for run.py (env=rps is implied)")
    args = parser.parse_args(argv)
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=["env=rps", *args.overrides])
    start = time.perf_counter()
    image_set = envs.image_set(cfg.env)
    print(f"{len(image_set.labels)} images at {cfg.env.image_size}x{cfg.env.image_size} ready in {time.perf_counter() - start:.1f} s")
    path = images.save_png(images.contact_sheet(image_set, args.per_class), Path(args.out))
    print(f"contact sheet written to {path}")
    return path


if __name__ == "__main__":
    main(sys.argv[1:])
