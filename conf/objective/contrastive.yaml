# @package pretrain.objective
# Contrastive pretraining (daqn/objectives/contrastive.py): InfoNCE over a projection head dropped at transfer;
# temporal positives where the corpus has time order (ATC, Stooke et al. 2021), else two random shifts of one image
# (CURL, Laskin et al. 2020; DrQ). The batch size is autoencoder.batch_size (the in-batch negatives).
_target_: daqn.objectives.contrastive.Contrastive
name: contrastive
temperature: 0.1     # ours; CURL learns a bilinear similarity, ATC and SimCLR use 0.1-0.5 with cosine similarity
projection: 128      # ours: the projection head's width (SimCLR and ATC use 128-256)
momentum: 0.99       # the target encoder's EMA, as MoCo and ATC (0.99) and CURL (0.95); null: no target (SimCLR)
positives: auto      # auto | temporal (the next observation of the rollout) | augmented (two random views)
shift: 0.1           # augmented views: images shifted by up to 10% of their size (DrQ: 4 of 84 pixels, ~5%); vectors jittered
