"""What the three entry scripts (train.py, generate.py, evaluate.py) share: the schemas registered with
Hydra's ConfigStore. The one module of the package that imports Hydra to register configs (training
imports `hydra.utils.instantiate` to build by `_target_`); the schemas themselves (`spodify.config`)
load no Hydra."""

from __future__ import annotations

from hydra.core.config_store import ConfigStore

from spodify.config import EvaluateConfig, GenerateConfig, TrainConfig, small_model

SCHEMAS = {"train_schema": TrainConfig, "generate_schema": GenerateConfig, "evaluate_schema": EvaluateConfig}


def register_configs() -> None:
    """Register train_schema, generate_schema, evaluate_schema (the first entry of conf/<script>.yaml's
    defaults list) and the config-group options defined in Python (model/mlp_small: `small_model()`)."""
    cs = ConfigStore.instance()
    for name, node in SCHEMAS.items():
        cs.store(name=name, node=node)
    cs.store(group="model", name="mlp_small", node=small_model())


__all__ = ["SCHEMAS", "register_configs"]
