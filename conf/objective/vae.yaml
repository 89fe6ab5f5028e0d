# @package pretrain.objective
# The VAE (Kingma & Welling 2014) and beta-VAE (Higgins et al. 2017): a Gaussian latent whose mean is the
# encoder's output (what DQN receives); a linear head gives the log-variance (daqn/objectives/vae.py).
_target_: daqn.objectives.vae.Variational
name: vae
beta: 1.0            # 1: the VAE; Higgins et al. use beta > 1 (e.g. 4) for disentangled codes
