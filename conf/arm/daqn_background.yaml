# @package _global_
# One arm of a comparison sweep: a (pretrain, transfer) pair. The method tag is still derived.
defaults:
  - override /pretrain: background
  - override /transfer: all
