# A contact sheet of the RPS image set: one labelled row of training images per class (daqn/sheet.py).
# Use: python -m daqn.sheet [preset=rps_small | env.images.path=photos/] [sheet.out=contact_sheet.png]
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
