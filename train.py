"""Train the spectral diffusion model: python train.py d=512 loss.lambda=0.3

  python train.py                                   # embedded chairs, d = 512, λ = 0.3, 40k steps
  python train.py data=airplanes trainer.max_steps=20000
  python train.py experiment=paper_data             # a named study (conf/experiment/)
  python train.py trainer=ddp trainer.devices=4     # Lightning DDP (conf/trainer/ddp.yaml)
  python train.py -m d=256,512,786,1000             # sweep: multirun/train/<time>/d=…
  python train.py -m loss.lambda=0,0.3,1            # the L_C / L_α ablations
  python train.py ckpt_path=last hydra.run.dir=outputs/train/<time>   # resume a run in place
  python train.py ckpt_path=outputs/train/<time>/checkpoints/last.ckpt  # resume into a new run dir

Writes <run dir>/checkpoints/last.ckpt, tensorboard/, previews/ and run.json.
"""

import sys

import hydra
from omegaconf import DictConfig

from spodify.config import check_group_overrides
from spodify.entry import register_configs
from spodify.validation import validate_config

register_configs()


@hydra.main(version_base=None, config_path="conf", config_name="train")
def main(cfg: DictConfig) -> None:
    validate_config(cfg, "train")  # a bad key fails here, before torch and Lightning are imported
    from spodify.training.run import train

    train(cfg)


if __name__ == "__main__":
    check_group_overrides(sys.argv[1:])  # +experiment=x is experiment=x now: say so, not Hydra's "Multiple values"
    main()
