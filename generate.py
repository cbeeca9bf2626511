"""Meshes from a trained run: python generate.py run_dir=outputs/train/<time> num_samples=16

  python generate.py run_dir=<run> num_samples=64          # <run>/samples/sample_0000.obj …, gallery.png
  python generate.py run_dir=<run> sampler.num_steps=32 out_dir=/tmp/s
  python generate.py run_dir=<run> mode=interpolate interpolate_ids=[0,5] interpolate_steps=8
  python generate.py mode=reconstruct d=512                # encoder round trip of the data set (no model)
"""

import hydra
from omegaconf import DictConfig

from spodify.entry import register_configs
from spodify.validation import validate_config

register_configs()


@hydra.main(version_base=None, config_path="conf", config_name="generate")
def main(cfg: DictConfig) -> None:
    validate_config(cfg, "generate")  # a bad key fails here, before torch and Lightning are imported
    from spodify.pipeline.generate import run_generate

    run_generate(cfg)


if __name__ == "__main__":
    main()
