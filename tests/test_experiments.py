"""The named experiment configs compose, and every d they sweep fits the basis of their data.

`python train.py -m experiment=ablation_d` once failed at d = 1000 after encoding and fitting:
1000 shapes minus the held-out shapes give a rank below 1000. These tests would have caught it.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from spodify.config import DataConfig, EncoderConfig
from spodify.data.sources import list_sources
from spodify.entry import register_configs
from spodify.pipeline.prepare import check_d_fits, fit_rank_bound, split_ids
from spodify.training.datamodule import SpectralDataModule
from spodify.validation import training_candidates

CONF = Path(__file__).resolve().parents[1] / "conf"
EXPERIMENTS = ["ablation_d", "ablation_loss", "ablation_limiter", "[ablation_d,cpu_schedule]",
               "[ablation_loss,cpu_schedule]", "[ablation_limiter,cpu_schedule]", "multi_category", "chairs64"]


def _compose(*overrides: str):
    register_configs()
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        return compose("train", overrides=list(overrides), return_hydra_config=True)


def _swept(cfg, key: str) -> list[str]:
    params = cfg.hydra.sweeper.params or {}
    return [v.strip() for v in str(params[key]).split(",")] if key in params else []


@pytest.mark.parametrize("n,vf,tf", [(20, 0.1, 0.1), (1000, 0.1, 0.1), (1250, 0.1, 0.1), (57, 0.25, 0.1), (10, 0.0, 0.0), (33, 0.0, 0.3)])
def test_bound_counts_the_fit_split(n, vf, tf):
    data = DataConfig(num_shapes=n, validation_fraction=vf, test_fraction=tf)
    ids = [s.id for s in list_sources(data)]
    candidates = split_ids(ids, vf, tf, data.seed)[0]
    assert len(candidates) == n - round(vf * n) - round(tf * n)
    assert fit_rank_bound(data, EncoderConfig()) == len(candidates)
    assert fit_rank_bound(data, EncoderConfig(max_rank=5)) == min(5, len(candidates))
    assert fit_rank_bound(DataConfig(num_shapes=n, validation_fraction=vf, test_fraction=tf, select="random", select_n=3), EncoderConfig()) == 3
    # select_n=null (the presets): every candidate, at most the paper's 1000
    auto = DataConfig(num_shapes=n, validation_fraction=vf, test_fraction=tf, select="random", select_n=None)
    assert fit_rank_bound(auto, EncoderConfig(max_rank=5000)) == min(1000, len(candidates))
    assert training_candidates(n, vf, tf) == len(candidates)


def test_d_above_the_rank_is_explained():
    data = DataConfig(num_shapes=20)  # 2 validation + 2 test held out → at most 16
    check_d_fits(16, data, EncoderConfig())
    with pytest.raises(ValueError, match=r"d=17 exceeds the largest possible basis rank 16.*data.num_shapes >= 21"):
        check_d_fits(17, data, EncoderConfig())
    with pytest.raises(ValueError, match=r"d=19 exceeds.*data.num_shapes >= 23"):  # 22 still holds out 2 + 2
        check_d_fits(19, data, EncoderConfig())
    with pytest.raises(ValueError, match=r"rank 800.*data.num_shapes >= 1250"):
        check_d_fits(1000, DataConfig(num_shapes=1000), EncoderConfig())
    with pytest.raises(ValueError, match=r"raise encoder.max_rank to >= 12"):
        check_d_fits(12, data, EncoderConfig(max_rank=10))
    with pytest.raises(ValueError, match=r"raise data.select_n to >= 6"):
        check_d_fits(6, DataConfig(num_shapes=20, select="random", select_n=5), EncoderConfig())


def test_datamodule_stops_before_encoding(tmp_path):
    dm = SpectralDataModule(d=17, data_cfg=OmegaConf.structured(DataConfig(num_shapes=20)),
                            encoder_cfg=OmegaConf.structured(EncoderConfig(resolution=16, workers=0)),
                            cache_dir=tmp_path, progress=False)
    with pytest.raises(ValueError, match="data.num_shapes >= 21"):
        dm.prepare_data()
    assert not (tmp_path / "stores").exists()  # nothing was encoded


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_experiment_composes_and_every_d_fits(experiment):
    cfg = _compose(f"experiment={experiment}")
    ds = [int(v) for v in _swept(cfg, "d")] or [int(cfg.d)]
    for d in ds:
        check_d_fits(d, cfg.data, cfg.encoder)  # raises if the sweep cannot run to the end
        cfg_d = _compose(f"experiment={experiment}", f"d={d}")  # the structured schema accepts each run's config
        assert cfg_d.d == d


def test_multi_category_is_the_measured_recipe():
    """docs/results.md's issue-28 recipe: the three families, conditional, autoguidance at w = 2."""
    cfg = _compose("experiment=multi_category")
    assert cfg.data.source == "multi" and list(cfg.data.families) == ["chairs", "airplanes", "tables"]
    assert cfg.conditioning.enabled is None and cfg.conditioning.guidance == "auto"  # auto: conditional for data=multi
    assert (cfg.guide.weight, cfg.batch_size, cfg.trainer.max_steps, cfg.scheduler.decay_steps) == (2.0, 256, 6000, 2000)
    assert cfg.ema.gamma == 2.0  # measured with it; the single-category default's 0 is not


def test_default_is_the_measured_128_recipe():
    """docs/results.md's default: R = 128, k = 8, n = 4000 of the 8000 training chairs, d = 512, the
    guide trained for the first 5000 steps, the power EMA at γ = 0 (the plain mean of the iterates); experiment=chairs64 is the
    previous default (R = 64, k = 1, n = 1000, the guide trained the whole run, γ = 2), the recipe
    otherwise the same."""
    cfg = _compose()
    assert (cfg.encoder.resolution, cfg.encoder.tanh_scale, cfg.d) == (128, 8.0, 512)
    assert (cfg.data.num_shapes, cfg.data.select, cfg.data.select_n, cfg.data.select_n_max) == (10000, "random", None, 4000)
    assert fit_rank_bound(cfg.data, cfg.encoder) == 1000  # the rank cap: d <= 1000, n = 4000 rows fit it
    old = _compose("experiment=chairs64")
    assert (old.encoder.resolution, old.encoder.tanh_scale, old.data.select_n_max, old.d) == (64, 1.0, 1000, 512)
    assert (cfg.guide.train_steps, old.guide.train_steps) == (5000, None)
    assert (cfg.ema.gamma, old.ema.gamma) == (0.0, 2.0)
    old.guide.train_steps = cfg.guide.train_steps
    old.ema.gamma = cfg.ema.gamma
    assert {k: v for k, v in old.items() if k not in ("encoder", "data", "hydra")} == {
        k: v for k, v in cfg.items() if k not in ("encoder", "data", "hydra")}
    paper = _compose("encoder=paper")
    assert (paper.encoder.resolution, paper.encoder.tanh_scale, paper.data.select_n_max) == (256, 1.0, 1000)


@pytest.mark.parametrize("num_shapes,expected", [(10000, 4000), (3000, 2400), (100, 80)])
def test_select_n_null_follows_num_shapes_up_to_the_cap(num_shapes, expected):
    """select_n=null picks min(select_n_max, every training candidate): a smaller data set still runs."""
    from spodify.validation import fit_count

    cfg = _compose(f"data.num_shapes={num_shapes}")
    assert fit_count(cfg.data, training_candidates(num_shapes, 0.1, 0.1)) == expected
    paper = _compose("encoder=paper", f"data.num_shapes={num_shapes}")
    assert fit_count(paper.data, training_candidates(num_shapes, 0.1, 0.1)) == min(1000, expected)


def test_ablation_d_is_the_paper_sweep():
    cfg = _compose("experiment=ablation_d")
    assert _swept(cfg, "d") == ["256", "512", "786", "1000"]
    assert fit_rank_bound(cfg.data, cfg.encoder) == 1000  # d ≤ n = 1000, as in the paper
    # a run's directory is named by its swept values only (d=512), not by the experiment list
    assert _compose("experiment=[ablation_d,cpu_schedule]", "d=512").hydra.job.override_dirname == "d=512"


def test_ablation_configs_set_what_the_paper_ablates():
    loss = _compose("experiment=ablation_loss")
    assert _swept(loss, "loss.lambda") == ["0", "0.3", "1"] and loss.encoder.limiter == "tanh"
    lim = _compose("experiment=ablation_limiter")
    assert lim.encoder.limiter == "none" and lim.loss["lambda"] == 0.0


def test_cpu_schedule_keeps_data_and_encoder():
    """The preset must not change the artifact's cache key: same data + encoder as without it."""
    for exp in ("ablation_d", "ablation_loss", "ablation_limiter"):
        base, cpu = _compose(f"experiment={exp}"), _compose(f"experiment=[{exp},cpu_schedule]")
        strip = lambda c: {k: v for k, v in OmegaConf.to_container(c.encoder).items() if k not in ("workers", "backend")}
        assert cpu.data == base.data and strip(cpu) == strip(base)
        assert cpu.num_threads == 1 and cpu.trainer.max_steps < base.trainer.max_steps
