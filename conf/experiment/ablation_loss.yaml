# @package _global_
# The paper's Table 3 loss ablations: python train.py -m experiment=ablation_loss
#   λ = 0.3 full model, λ = 0 "w/o L_C", λ = 1 "w/o L_α".
# The limiter row ("w/o g") is experiment=ablation_limiter; run both into sibling
# directories and `python evaluate.py sweep_dir=<their parent>` gives the whole table.
# encoder.limiter is listed (one value) so the table has a limiter column for every row.
hydra:
  sweeper:
    params:
      loss.lambda: 0,0.3,1
      encoder.limiter: tanh
