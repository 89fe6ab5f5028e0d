# A contact sheet of the RPS image set: one labelled row of training images per class (daqn/commands/sheet.py).
# Use: python -m daqn.commands.sheet [preset=rps_small | env.images.path=photos/] [sheet.out=contact_sheet.png]
defaults:
  - experiment
  - override env: rps
  - _self_

sheet:
  out: contact_sheet.png
  per_class: 8

hydra:
  job:
    name: sheet
  help:   # the tool's own usage, not the 100-odd lines of the experiment config (--cfg job prints those)
    template: |
      python -m daqn.commands.sheet [overrides]: a contact sheet of the RPS image set, one labelled row of training images per
      class.
      Its own settings: sheet.out (the PNG), sheet.per_class. The image set as for run.py: preset=rps_small,
      env.images.path=photos/, env.image_size=...
      Print the resolved config with --cfg job; the defaults tree with --info defaults.
