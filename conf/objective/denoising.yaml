# @package pretrain.objective
# The denoising auto-encoder (Vincent et al. 2008): reconstruct the clean input from a corrupted one
# (daqn/objectives/denoising.py).
_target_: daqn.objectives.denoising.Denoising
name: denoising
noise: gaussian      # gaussian: x + level * N(0, 1) on the network's input (CartPole's raw state, an image's [0, 1]
                     # pixels); masking: each input value zeroed with probability `level` (Vincent et al.'s masking noise)
level: 0.1           # ours: Vincent et al. swept 0-0.5 for masking; 0.1 is a tenth of a pixel's range, or of a unit state
