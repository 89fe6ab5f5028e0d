# DAQN with the pretrained encoder kept fixed: every encoder layer copied, only the Q head trains (method daqn-<corpus>-frozen).
depth: all
freeze: true
