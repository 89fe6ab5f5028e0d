# @package pretrain.objective
# The paper's auto-encoder: reconstruct the input with MSE (daqn/objectives/ae.py).
_target_: daqn.objectives.ae.AutoEncoding
name: ae
