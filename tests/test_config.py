"""Composing the configs as a user does (data=…, encoder=…, experiments), and start-up validation:
every bad choice or range fails before any work, naming the key and what is allowed."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import pytest
import trimesh
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from spodify.config import DEFAULT_SELECT_N, DataConfig, EvaluateConfig, TrainerConfig, check_group_overrides
from spodify.data.sources import list_sources
from spodify.entry import register_configs
from spodify.pipeline.prepare import fit_rank_bound
from spodify.validation import ConfigError, validate_config

CONF = Path(__file__).resolve().parents[1] / "conf"


def _compose(name: str, *overrides: str):
    register_configs()
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        return compose(name, overrides=list(overrides))


@pytest.mark.parametrize("name", ["train", "generate", "evaluate"])
def test_defaults_are_valid(name):
    validate_config(_compose(name), name)


@pytest.mark.parametrize("experiment", sorted(p.stem for p in (Path(__file__).parents[1] / "conf" / "experiment").glob("*.yaml")))
def test_experiments_are_valid(experiment):
    validate_config(_compose("train", f"experiment={experiment}"), "train")


def test_experiment_and_trainer_are_groups_of_the_defaults_list():
    """experiment=… and trainer=… select without '+' (both are in train.yaml's defaults list)."""
    plain = _compose("train", "experiment=paper_data")
    assert _compose("train", "+experiment=[paper_data]") == plain  # the list form with '+' still composes
    assert plain.data.num_shapes == 1000 and plain.train_rows == "fit"
    with pytest.raises(Exception, match="Multiple values for experiment"):  # Hydra's refusal ...
        _compose("train", "+experiment=paper_data")
    with pytest.raises(SystemExit, match=r"drop the '\+': experiment=paper_data"):  # ... which train.py words plainly
        check_group_overrides(["d=8", "+experiment=paper_data"])
    with pytest.raises(SystemExit, match=r"drop the '\+': trainer=ddp"):
        check_group_overrides(["+trainer=ddp"])
    check_group_overrides(["+experiment=[paper_data,cpu_schedule]", "+trainer.detect_anomaly=true", "++d=4", "trainer=ddp"])

    ddp, default = _compose("train", "trainer=ddp", "trainer.devices=4").trainer, _compose("train").trainer
    assert (ddp.strategy, ddp.devices, default.strategy, default.devices) == ("ddp", 4, "auto", 1)
    same = {k for k in default if k not in ("strategy", "devices")}
    assert {k: ddp[k] for k in same} == {k: default[k] for k in same}  # ddp changes only what it names
    assert OmegaConf.to_container(default) == asdict(TrainerConfig())  # the schema's values, nothing else
    assert _compose("train", "+trainer.detect_anomaly=true").trainer.detect_anomaly is True  # any other Trainer argument
    with pytest.raises(Exception, match="max_step"):  # a typo in a known key fails at start-up
        _compose("train", "trainer.max_step=5")


# The primary configs and each group's default option: they pick groups and say what a key
# means, but every value is the schema's (spodify.config, EvaluateConfig), so it lives once.
VALUE_FREE = ["train.yaml", "generate.yaml", "evaluate.yaml", "trainer/default.yaml", "encoder/default.yaml", "model/mlp.yaml"]


@pytest.mark.parametrize("name", VALUE_FREE)
def test_default_configs_restate_no_schema_value(name):
    body = OmegaConf.to_container(OmegaConf.load(CONF / name)) or {}
    body = {k: v for k, v in body.items() if k not in ("defaults", "hydra")}
    assert body == {}, f"conf/{name} sets {sorted(body)}: defaults live in the schema (spodify.config); a YAML file sets only a choice"


def test_the_composed_defaults_are_the_schemas():
    from spodify.config import GenerateConfig, TrainConfig

    assert OmegaConf.to_container(_compose("evaluate")) == asdict(EvaluateConfig())
    for name, schema, groups in (("train", TrainConfig, ("data",)), ("generate", GenerateConfig, ("data",))):
        composed = OmegaConf.to_container(_compose(name), enum_to_str=True)
        plain = OmegaConf.to_container(OmegaConf.structured(schema), enum_to_str=True)
        assert {k: v for k, v in composed.items() if k not in groups} == {k: v for k, v in plain.items() if k not in groups}, name


def test_default_data_trains_on_every_training_shape_and_paper_data_on_the_fit_rows():
    default = _compose("train")
    assert (default.data.num_shapes, default.data.select, default.data.select_n, default.train_rows) == (10000, "random", None, "all")
    assert fit_rank_bound(default.data, default.encoder) == 1000  # 4000 fit rows, the rank capped at encoder.max_rank
    paper = _compose("train", "experiment=paper_data")
    assert (paper.data.num_shapes, paper.data.select, paper.train_rows) == (1000, "all", "fit")
    assert fit_rank_bound(paper.data, paper.encoder) == 800  # 100 validation + 100 test references held out


def test_data_airplanes_and_encoder_paper_compose():
    cfg = _compose("train", "data=airplanes", "encoder=paper")
    assert (cfg.data.source, cfg.data.family, cfg.data.name) == ("procedural", "airplanes", "airplanes")
    assert (cfg.encoder.resolution, cfg.encoder.tanh_scale) == (256, 1.0)  # the paper's R and k; the rest is the default encoder
    default = _compose("train").encoder
    paper_keys = ("resolution", "tanh_scale")
    assert {k: v for k, v in cfg.encoder.items() if k not in paper_keys} == {k: v for k, v in default.items() if k not in paper_keys}
    assert cfg.data.select_n_max == DEFAULT_SELECT_N == DataConfig().select_n_max  # at most the paper's n = 1000 fit rows
    validate_config(cfg, "train")
    assert [s.id for s in list_sources(_compose("train", "data=airplanes", "data.num_shapes=3").data)] == [
        "airplanes_00000", "airplanes_00001", "airplanes_00002"]


def _box(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.creation.box().export(path)


def test_data_shapenet_modelnet_folder_compose_and_list(tmp_path):
    sn = tmp_path / "shapenet"
    _box(sn / "03001627" / "m1" / "model.obj")  # v1 layout
    _box(sn / "03001627" / "m2" / "models" / "model_normalized.obj")  # v2 layout
    _box(sn / "02691156" / "p1" / "model.obj")
    cfg = _compose("train", "data=shapenet", f"data.root={sn}", "data.categories=[03001627]")
    validate_config(cfg, "train")
    assert [s.id for s in list_sources(cfg.data)] == ["03001627_m1", "03001627_m2"]

    mn = tmp_path / "modelnet"
    for split in ("train", "test"):
        _box(mn / "chair" / split / f"chair_{split}.off")
    _box(mn / "desk" / "train" / "desk_1.off")
    cfg = _compose("train", "data=modelnet", f"data.root={mn}", "data.split=train")
    validate_config(cfg, "train")
    assert [s.id for s in list_sources(cfg.data)] == ["chair_train", "desk_1"]
    assert [s.id for s in list_sources(_compose("train", "data=modelnet", f"data.root={mn}", "data.categories=[chair]").data)] == [
        "chair_train_chair_train", "chair_test_chair_test"]

    _box(tmp_path / "folder" / "a" / "x.obj")
    _box(tmp_path / "folder" / "b" / "x.glb")
    cfg = _compose("train", "data=folder", f"data.root={tmp_path / 'folder'}")
    validate_config(cfg, "train")
    assert [s.id for s in list_sources(cfg.data)] == ["a__x", "b__x"]  # duplicate stems get their paths


BAD_TRAIN = [
    (["encoder.limiter=tanhh"], "encoder.limiter='tanhh' is not one of: tanh, clip, none"),
    (["encoder.wavelet=coif99"], "encoder.wavelet='coif99' is not one of: "),
    (["encoder.wavelet_mode=periodization"], "encoder.wavelet_mode='periodization' is not one of: zero, constant, symmetric"),
    (["encoder.resolution=4"], "encoder.resolution=4 is outside the allowed range [8, inf]"),
    (["encoder.tanh_scale=0"], "encoder.tanh_scale=0.0 is outside the allowed range (0.0, inf]"),
    (["encoder.pad=0.5"], "encoder.pad=0.5 is outside the allowed range [0.0, 0.5)"),
    (["encoder.max_rank=0"], "encoder.max_rank=0 is outside"),
    (["data.source=foldr"], "data.source='foldr' is not one of: procedural, folder, shapenet, modelnet"),
    (["data.family=boats"], "data.family='boats' is not one of: chairs, airplanes"),
    (["data.select=best"], "data.select='best' is not one of: all, random, cluster"),
    (["data.test_fraction=1.0"], "data.test_fraction=1.0 is outside the allowed range [0.0, 1.0)"),
    (["data.validation_fraction=-0.1"], "data.validation_fraction=-0.1 is outside the allowed range [0.0, 1.0)"),
    (["data.validation_fraction=0.5", "data.test_fraction=0.5"], "data.validation_fraction=0.5 + data.test_fraction=0.5 must stay below 1"),
    (["data.select=random", "data.select_n=0"], "data.select_n=0 is outside the allowed range [1, inf]"),
    (["data.num_shapes=64", "d=32", "data.select_n=1000"],
     "data.select_n=1000 exceeds the 52 training candidates (64 shapes, data.validation_fraction=0.1 and "
     "data.test_fraction=0.1 hold out 12): set data.select_n <= 52"),
    (["data.num_shapes=64", "data.select=cluster", "data.select_n=53", "d=16"], "data.select_n=53 exceeds the 52 training candidates"),
    (["data.num_shapes=64"], "d=512 exceeds the largest possible basis rank 52: data 'chairs' has 64 shapes; "
                             "data.validation_fraction=0.1 and data.test_fraction=0.1 hold out 12, the basis is fitted on the rest "
                             "(encoder.max_rank=1000). Choose d <= 52, or set data.num_shapes >= 640."),
    (["d=600", "data.select_n=500"], "Choose d <= 500, or raise data.select_n to >= 600."),
    (["d=1200", "encoder.max_rank=2000", "data.select_n_max=1000"], "set data.select_n >= 1200 (null selects at most data.select_n_max=1000)"),
    (["data.select_n_max=0"], "data.select_n_max"),
    (["d=1200"], "Choose d <= 1000, or raise encoder.max_rank to >= 1200."),
    (["data=folder", "data.root=/nowhere", "d=1200"], "d=1200 exceeds encoder.max_rank=1000"),
    (["data.num_shapes=3", "data.validation_fraction=0.5", "data.test_fraction=0.4", "d=1"],
     "data.validation_fraction=0.5 and data.test_fraction=0.4 hold out 3: all 3 shapes"),
    (["scheduler.decay_steps=100", "trainer.max_steps=-1"], "scheduler.decay_steps=100 needs trainer.max_steps > 0"),
    (["scheduler.warmup_steps=30", "scheduler.decay_steps=80", "trainer.max_steps=100"],
     "scheduler.warmup_steps=30 + scheduler.decay_steps=80 exceed trainer.max_steps=100"),
    (["sampler.S_min=2", "sampler.S_max=1"], "sampler.S_min=2.0 must not exceed sampler.S_max=1.0"),
    (["guide.sigma_lo=2", "guide.sigma_hi=1"], "guide.sigma_lo=2.0 must not exceed guide.sigma_hi=1.0"),
    (["data.num_shapes=0"], "data.num_shapes=0 is outside"),
    (["d=0"], "d=0 is outside the allowed range [1, inf]"),
    (["train_rows=every"], "train_rows='every' is not one of: fit, all"),
    (["alpha_normalization=zscore"], "alpha_normalization='zscore' is not one of: minmax, standard, global"),
    (["model.width=-3"], "model.width=-3 is outside the allowed range [1, inf]"),
    (["model.depth=0"], "model.depth=0 is outside"),
    (["model.emb_dim=0"], "model.emb_dim=0 is outside"),
    (["model.dropout=1.0"], "model.dropout=1.0 is outside the allowed range [0.0, 1.0)"),
    (["model.embedding=sinus"], "model.embedding='sinus' is not one of: fourier, positional"),
    (["batch_size=0"], "batch_size=0 is outside"),
    (["loss.lambda=1.5"], "loss.lambda=1.5 is outside the allowed range [0.0, 1.0]"),
    (["loss.basis_mode=exact"], "loss.basis_mode='exact' is not one of: closed_form, materialize"),
    (["ema.decay=1.0"], "ema.decay=1.0 is outside the allowed range [0.0, 1.0)"),
    (["ema.gamma=-1"], "ema.gamma=-1.0 is outside the allowed range [0.0, inf]"),
    (["optim.lr=0"], "optim.lr=0.0 is outside"),
    (["sampler.num_steps=0"], "sampler.num_steps=0 is outside the allowed range [1, inf]"),
    (["sampler.sigma_min=0"], "sampler.sigma_min=0.0 is outside"),
    (["sampler.sigma_max=0.001"], "sampler.sigma_max=0.001 must exceed sampler.sigma_min=0.002"),
    (["sampler.rho=-1"], "sampler.rho=-1.0 is outside"),
    (["optim._target_=AdamW"], "optim._target_='AdamW' must be a dotted name such as torch.optim.AdamW"),
    (["optim._partial_=false"], "optim._partial_=False is not one of: True"),
    (["model._target_=my net"], "model._target_='my net' must be a dotted name"),
    (["trainer.max_steps=-2"], "trainer.max_steps=-2 is outside the allowed range [-1, inf]"),
    (["trainer.num_nodes=0"], "trainer.num_nodes=0 is outside"),
    (["trainer.val_check_interval=0"], "trainer.val_check_interval=0 is outside"),
]


# Bounds at equality: each open bound refused exactly at its edge, each closed one accepted there.
AT_THE_EDGE_REFUSED = [
    (["sampler.sigma_min=0.5", "sampler.sigma_max=0.5"], "sampler.sigma_max=0.5 must exceed sampler.sigma_min=0.5"),
    (["ema.decay=1.0"], "ema.decay=1.0 is outside the allowed range [0.0, 1.0)"),
    (["model.dropout=1.0"], "model.dropout=1.0 is outside"),
    (["optim.lr=0.0"], "optim.lr=0.0 is outside"),
    (["sampler.rho=0.0"], "sampler.rho=0.0 is outside"),
    (["loss.P_std=0.0"], "loss.P_std=0.0 is outside"),
    (["guide.sigma_lo=1.0000001", "guide.sigma_hi=1.0"], "guide.sigma_lo=1.0000001 must not exceed guide.sigma_hi=1.0"),
]
AT_THE_EDGE_ACCEPTED = [
    ["sampler.sigma_min=0.5", "sampler.sigma_max=0.5000001"],
    ["loss.lambda=0.0"], ["loss.lambda=1.0"], ["ema.decay=0.0"], ["model.dropout=0.0"], ["ema.gamma=0.0"],
    ["guide.sigma_lo=1.0", "guide.sigma_hi=1.0"], ["sampler.S_churn=0.0"], ["optim.weight_decay=0.0"],
]


@pytest.mark.parametrize("overrides, message", AT_THE_EDGE_REFUSED, ids=[" ".join(o) for o, _ in AT_THE_EDGE_REFUSED])
def test_an_open_bound_is_refused_at_equality(overrides, message):
    with pytest.raises(ConfigError) as err:
        validate_config(_compose("train", *overrides), "train")
    assert message in str(err.value)
    assert str(err.value).count("\n") == 1  # exactly this one problem


@pytest.mark.parametrize("overrides", AT_THE_EDGE_ACCEPTED, ids=[" ".join(o) for o in AT_THE_EDGE_ACCEPTED])
def test_a_closed_bound_is_accepted_at_equality(overrides):
    validate_config(_compose("train", *overrides), "train")


@pytest.mark.parametrize("overrides, message", BAD_TRAIN, ids=[o[0] for o, _ in BAD_TRAIN])
def test_bad_train_settings_are_named(overrides, message):
    with pytest.raises(ConfigError) as err:
        validate_config(_compose("train", *overrides), "train")
    assert message in str(err.value)
    assert str(err.value).count("\n") == 1  # exactly this one problem


def test_every_problem_is_listed_at_once():
    with pytest.raises(ConfigError) as err:
        validate_config(_compose("train", "d=0", "encoder.limiter=tanhh", "model.width=-3"), "train")
    lines = str(err.value).splitlines()
    assert lines[0] == "invalid train config:" and len(lines) == 4


def test_reconstruct_may_ask_for_more_features_than_the_basis_has():
    validate_config(_compose("generate", "mode=reconstruct", "data.num_shapes=20", "d=64"), "generate")  # clipped to the rank, with a note


def test_artifact_dir_skips_the_data_and_encoder_checks():
    validate_config(_compose("train", "artifact_dir=/some/artifact", "encoder.limiter=tanhh"), "train")


BAD_GENERATE = [
    (["mode=sampl"], "mode='sampl' is not one of: sample, interpolate, reconstruct"),
    (["baseline=gauss"], "baseline='gauss' is not one of: None, oracle, gaussian"),
    (["num_samples=0"], "num_samples=0 is outside"),
    (["interpolate_steps=1"], "interpolate_steps=1 is outside the allowed range [2, inf]"),
    (["interpolate_space=beta"], "interpolate_space='beta' is not one of: latent, alpha"),
    (["mesh_format=fbx"], "mesh_format='fbx' is not one of: obj, ply, stl, off, glb"),
    (["sampler.num_steps=0"], "sampler.num_steps=0 is outside"),
    (["mode=reconstruct", "encoder.limiter=tanhh"], "encoder.limiter='tanhh' is not one of"),
    (["mode=reconstruct", "d=0"], "d=0 is outside"),
    (["mode=reconstruct", "n_points=0"], "n_points=0 is outside"),
    (["mode=reconstruct", "inputs=/x", "data.select=best"], "data.select='best' is not one of"),
    (["guidance_interval=[1.0,0.5]"], "guidance_interval=[1.0, 0.5] needs 0 <= lo <= hi"),
    (["guidance_interval=[1.0]"], "guidance_interval=[1.0] must be two noise levels [lo, hi]"),
]


@pytest.mark.parametrize("overrides, message", BAD_GENERATE, ids=[" ".join(o) for o, _ in BAD_GENERATE])
def test_bad_generate_settings_are_named(overrides, message):
    with pytest.raises(ConfigError, match="invalid generate config") as err:
        validate_config(_compose("generate", *overrides), "generate")
    assert message in str(err.value)


@pytest.mark.parametrize("overrides, message", [
    (["normalization=unit_ball"], "normalization='unit_ball' is not one of: unit_cube, unit_sphere"),
    (["n_points=0"], "n_points=0 is outside"),
    (["max_references=0"], "max_references=0 is outside"),
    (["chamfer_threads=0"], "chamfer_threads=0 is outside"),
    (["emd_method=hungarian"], "emd_method='hungarian' is not one of: auction, exact, sinkhorn"),
    (["emd_eps=0"], "emd_eps=0.0 is outside the allowed range (0.0, inf]"),
    (["emd_eps=-1e-3"], "emd_eps=-0.001 is outside the allowed range (0.0, inf]"),
    (["guidance_interval=[2,1]"], "guidance_interval=[2.0, 1.0] needs 0 <= lo <= hi"),
])
def test_bad_evaluate_settings_are_named(overrides, message):
    with pytest.raises(ConfigError) as err:
        validate_config(_compose("evaluate", *overrides), "evaluate")
    assert message in str(err.value)
    with pytest.raises(ConfigError, match="normalization"):  # the dataclass evaluate.py builds is checked too
        from spodify.pipeline.evaluate import evaluate

        evaluate(EvaluateConfig(samples="a", references="b", normalization="unit_ball"))


def test_evaluate_emd_keys_default_and_dataclass_checks():
    cfg = _compose("evaluate")
    assert (cfg.emd, cfg.emd_method, cfg.emd_eps) == (False, "auction", 1e-4)
    assert isinstance(cfg.emd_eps, float)
    validate_config(_compose("evaluate", "emd=true", "emd_method=exact", "emd_eps=1e-3"), "evaluate")
    with pytest.raises(ConfigError, match="emd_method='lsa' is not one of"):
        validate_config(EvaluateConfig(samples="a", references="b", emd=True, emd_method="lsa"), "evaluate")
    with pytest.raises(ConfigError, match="emd='yes' is not one of: True, False"):
        validate_config(EvaluateConfig(samples="a", references="b", emd="yes"), "evaluate")


def test_train_stops_before_any_work(tmp_path):
    from spodify.training.run import train

    cfg = _compose("train", "encoder.limiter=tanhh", f"paths.cache_dir={tmp_path / 'cache'}")
    with pytest.raises(ConfigError, match="encoder.limiter"):
        train(cfg, run_dir=tmp_path / "run")
    assert not (tmp_path / "cache").exists() and not (tmp_path / "run").exists()


def test_config_from_record_drops_unknown_keys_and_defaults_missing_ones():
    """An artifact's recorded data/encoder dict back to its schema (spodify.config.config_from_record):
    a key an older version wrote and the schema no longer has is dropped, a key it lacks takes the default."""
    from spodify.config import EncoderConfig, config_from_record

    data = config_from_record(DataConfig, {"num_shapes": 12, "family": "tables", "gone_key": 3})
    assert (data.num_shapes, data.family, data.select_n_max) == (12, "tables", DataConfig().select_n_max)
    enc = config_from_record(EncoderConfig, {"resolution": 32, "tanh_scale": 2.0, "removed": True})
    assert (enc.resolution, enc.tanh_scale, enc.wavelet) == (32, 2.0, EncoderConfig().wavelet)
    assert config_from_record(DataConfig, None) == DataConfig()
