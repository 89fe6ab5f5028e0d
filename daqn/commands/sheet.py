"""Write a contact sheet of the RPS image set: one labelled row per class.

python -m daqn.commands.sheet [sheet.out=contact_sheet.png] [sheet.per_class=8] [overrides as for run.py]
e.g.  python -m daqn.commands.sheet preset=rps_small      or      python -m daqn.commands.sheet env.images.path=photos/
"""

if __name__ == "__main__":  # --help answers before the imports below, which load torch (seconds on a busy machine)
    from daqn.cli import answer_help

    answer_help(__doc__)

import time
from pathlib import Path

from omegaconf import DictConfig

from daqn.cli import hydra_app
from daqn.data import imageset
from daqn.data.contact_sheet import contact_sheet, save_png
from daqn.errors import positive_int


def run(cfg: DictConfig) -> Path:
    positive_int(cfg.sheet.per_class, "sheet.per_class")
    start = time.perf_counter()
    image_set = imageset.for_env(cfg.env)
    size = cfg.env.image_size
    print(f"{len(image_set.labels)} images at {size}x{size} ready in {time.perf_counter() - start:.1f} s")
    path = save_png(contact_sheet(image_set, cfg.sheet.per_class), Path(cfg.sheet.out))
    print(f"contact sheet written to {path}")
    return path


main = hydra_app("sheet", run, usage=__doc__)

if __name__ == "__main__":
    main()
