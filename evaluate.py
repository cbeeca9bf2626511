"""The paper's metric tables: python evaluate.py run_dir=outputs/train/<time>

  python evaluate.py run_dir=<run>                          # <run>/eval/report.html, metrics.{json,csv,md}, efficiency.md, novelty.png
  python evaluate.py samples=<dir> references=<dir> [train=<dir>]   # any two mesh sets, one protocol
  python evaluate.py sweep_dir=multirun/train/<time>        # one row per run, its overrides as columns
"""

import hydra
from omegaconf import DictConfig, OmegaConf

from spodify.config import EvaluateConfig
from spodify.entry import register_configs
from spodify.pipeline.evaluate import evaluate

register_configs()


@hydra.main(version_base=None, config_path="conf", config_name="evaluate")
def main(cfg: DictConfig) -> None:
    evaluate(EvaluateConfig(**OmegaConf.to_container(cfg, resolve=True)))


if __name__ == "__main__":
    main()
