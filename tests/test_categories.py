"""Several categories, one model (issue 28): labels from the sources through the store and the
artifact to the DataModule, per-category splits and fit quotas, the class-conditional denoiser."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from spodify.config import DataConfig, EncoderConfig
from spodify.data.sources import category_names, folder_sources, list_sources
from spodify.pipeline.prepare import category_quotas, split_ids, split_ids_by_category
from spodify.testing import make_synthetic_artifact
from spodify.validation import ConfigError, validate_config

# ----------------------------------------------------------------------------------------- sources


def test_multi_sources_label_each_family_and_keep_ids_apart():
    data = DataConfig(name="multi", source="multi", families=["chairs", "airplanes", "tables"], num_shapes=4)
    sources = list_sources(data)
    assert len(sources) == 12 and len({s.id for s in sources}) == 12
    assert category_names(sources) == ["chairs", "airplanes", "tables"]
    assert [s.category for s in sources] == ["chairs"] * 4 + ["airplanes"] * 4 + ["tables"] * 4
    assert all(s.family == s.category for s in sources)
    capped = list_sources(
        DataConfig(name="multi", source="multi", families=["tables", "chairs"], num_shapes=4, max_shapes=2)
    )
    assert [s.id for s in capped] == [
        "tables_00000",
        "tables_00001",
        "chairs_00000",
        "chairs_00001",
    ]  # max_shapes per category


def _write_box(path: Path, size: float = 0.5) -> None:
    import trimesh

    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.creation.box(extents=[size, size * 0.7, size * 0.4]).export(path)


def test_folder_labels_come_from_the_first_subfolder(tmp_path):
    for cat, names in {"lamps": ["a", "b"], "mugs": ["c"]}.items():
        for n in names:
            _write_box(tmp_path / cat / "deep" / f"{n}.obj")
    _write_box(tmp_path / "loose.obj")
    by_id = {s.id: s.category for s in folder_sources(str(tmp_path))}
    assert by_id == {"a": "lamps", "b": "lamps", "c": "mugs", "loose": ""}


def test_multi_roots_are_one_category_each_named_after_the_folder(tmp_path):
    for cat in ("03001627", "04379243"):
        for n in ("x", "y"):
            _write_box(tmp_path / cat / n / "models" / "model_normalized.obj")
    data = DataConfig(
        name="multi",
        source="multi",
        families=["tables"],
        num_shapes=1,
        roots=[str(tmp_path / "03001627"), str(tmp_path / "04379243")],
    )
    sources = list_sources(data)
    assert category_names(sources) == ["tables", "03001627", "04379243"]
    assert len({s.id for s in sources}) == 5 and all(s.id.startswith(s.category) for s in sources)


def test_multi_config_is_validated():
    good = {"data": {"source": "multi", "families": ["chairs", "tables"], "num_shapes": 10}}
    validate_config(good, "train")
    with pytest.raises(ConfigError, match="lamps"):
        validate_config({"data": {"source": "multi", "families": ["chairs", "lamps"], "num_shapes": 10}}, "train")
    with pytest.raises(ConfigError, match="needs data.families"):
        validate_config({"data": {"source": "multi", "families": [], "roots": [], "num_shapes": 10}}, "train")
    with pytest.raises(ConfigError, match="select_quota"):
        validate_config(
            {"data": {"source": "multi", "families": ["chairs"], "num_shapes": 10, "select_quota": "fair"}}, "train"
        )


# ----------------------------------------------------------------------------- splits and quotas


def test_split_per_category_holds_out_each_category_alike_and_one_category_is_unchanged():
    ids = [f"c{k}_{i:03d}" for k, n in enumerate((50, 30, 20)) for i in range(n)]
    cat = {i: i.split("_")[0] for i in ids}
    cand, val, test = split_ids_by_category(ids, cat, 0.1, 0.2, seed=3)
    for c, n in (("c0", 50), ("c1", 30), ("c2", 20)):
        assert sum(cat[i] == c for i in val) == round(0.1 * n)
        assert sum(cat[i] == c for i in test) == round(0.2 * n)
    assert sorted(cand + val + test) == sorted(ids) and not set(val) & set(test)
    one = {i: "chairs" for i in ids}
    assert split_ids_by_category(ids, one, 0.1, 0.2, seed=3) == split_ids(ids, 0.1, 0.2, seed=3)


@pytest.mark.parametrize(
    "counts,n,rule,want",
    [
        ([100, 100, 100], 30, "proportional", [10, 10, 10]),
        ([200, 100, 100], 40, "proportional", [20, 10, 10]),
        ([200, 100, 100], 40, "equal", [14, 13, 13]),
        ([200, 100, 5], 60, "equal", [28, 27, 5]),  # a small category gives all it has, the rest share
        ([10, 3], 50, "proportional", [10, 3]),  # never more than there is
        ([7, 0, 5], 6, "proportional", [4, 0, 2]),
    ],
)
def test_category_quotas(counts, n, rule, want):
    got = category_quotas(counts, n, rule)
    assert got == want
    assert sum(got) == min(n, sum(counts)) and all(q <= c for q, c in zip(got, counts))


# ------------------------------------------------------------------- store → artifact → DataModule


@pytest.fixture(scope="module")
def multi_artifact(tmp_path_factory):
    from spodify.encoder.artifact import SpectralArtifact
    from spodify.pipeline.prepare import prepare_artifact

    cache = tmp_path_factory.mktemp("multi_cache")
    data = DataConfig(
        name="multi",
        source="multi",
        families=["chairs", "airplanes", "tables"],
        num_shapes=8,
        validation_fraction=0.25,
        test_fraction=0.25,
        select="random",
        select_n=6,
    )
    enc = EncoderConfig(resolution=24, workers=0, max_rank=64, pictures=False)
    return SpectralArtifact.load(prepare_artifact(data, enc, cache, progress=False)), data


def test_labels_survive_store_artifact_and_datamodule(multi_artifact):
    from spodify.training.datamodule import SpectralDataModule

    art, data = multi_artifact
    assert art.meta["failures"] == []  # at 24³ every shape has an interior (the counts below rely on it)
    assert art.categories == ["chairs", "airplanes", "tables"]
    truth = {s.id: s.category for s in list_sources(data)}
    for split in ("fit", "projected", "validation", "test"):
        ids = art.split_ids(split)
        assert [art.categories[k] for k in art.labels(split)] == [truth[i] for i in ids], split
    # validation and test per category: 2 of each category's 8 shapes each; the fit rows 2 per category (quota)
    for split in ("validation", "test"):
        assert np.bincount(art.labels(split), minlength=3).tolist() == [2, 2, 2]
    assert np.bincount(art.labels("fit"), minlength=3).tolist() == [2, 2, 2]
    dm = SpectralDataModule(d=5, batch_size=4, artifact_dir=art.root, train_rows="all")
    dm.setup("fit")
    _, train_ids = art.training_rows(5, include_projected=True)
    assert [art.categories[k] for k in dm.train_labels.tolist()] == [truth[i] for i in train_ids]
    # every batch: α̂ rows and their own labels (row i of train_alpha keeps label i)
    lookup = {tuple(np.round(r, 5)): int(lab) for r, lab in zip(dm.train_alpha.numpy(), dm.train_labels.numpy())}
    for alpha, labels in list(dm.train_dataloader())[:3]:
        assert [lookup[tuple(np.round(r, 5))] for r in alpha.numpy()] == labels.tolist()
    ((va, vl),) = list(dm.val_dataloader())
    assert vl.tolist() == art.labels("validation").tolist()
    assert dm.label_info() == {"categories": ["chairs", "airplanes", "tables"], "category_counts": [4, 4, 4]}


def test_an_artifact_without_labels_has_one_implicit_category(tmp_path):
    art = make_synthetic_artifact(tmp_path / "a", n_fit=12, n_heldout=3)
    assert "categories" not in art.meta and art.num_categories == 1
    assert art.labels("fit").tolist() == [0] * 12 and art.labels("test").tolist() == [0] * 3
    art2 = make_synthetic_artifact(tmp_path / "b", n_fit=12, n_heldout=3, categories=["x", "y", "z"])
    assert art2.categories == ["x", "y", "z"] and art2.labels("validation").tolist() == [0, 1, 2]
    assert art2.category_index("y") == 1 and art2.category_index("2") == 2
    with pytest.raises(ValueError, match="x, y, z"):
        art2.category_index("w")


def test_one_family_keeps_its_artifact_key(tmp_path):
    """Labels enter the artifact key only with several categories: a single-family artifact keeps its directory."""
    from spodify.encoder.encode import encoder_settings
    from spodify.pipeline.prepare import artifact_dir_for

    data, enc = DataConfig(), EncoderConfig()
    splits = {"candidates": ["k1", "k2"], "validation": ["k3"], "test": ["k4"]}
    base = artifact_dir_for(Path("/c"), data, enc, encoder_settings(enc), splits)
    assert artifact_dir_for(Path("/c"), data, enc, encoder_settings(enc), splits, None) == base
    labelled = artifact_dir_for(
        Path("/c"), data, enc, encoder_settings(enc), splits, {"categories": ["a", "b"], "labels": [0, 1, 0, 1]}
    )
    assert labelled != base
    assert (
        artifact_dir_for(
            Path("/c"), data, enc, encoder_settings(enc), splits, {"categories": ["a", "b"], "labels": [0, 1, 1, 1]}
        )
        != labelled
    )


# ------------------------------------------------------------------------------- the denoiser


def _seeded(num_classes: int = 0, **kw):
    from spodify.diffusion.denoiser import MLPDenoiser

    torch.manual_seed(0)
    net = MLPDenoiser(
        d=8, width=16, depth=2, emb_dim=8, **({"num_classes": num_classes} if num_classes or kw.get("explicit") else {})
    )
    for p in net.parameters():
        if p.dim() > 1:
            torch.nn.init.normal_(p, std=0.1)
    return net


def test_num_classes_zero_is_the_network_before_labels():
    """num_classes=0 builds the same parameters, from the same random draws, with the same output as the
    network before labels existed: the sum below was recorded with that code (main at 923bcea)."""
    old_keys = [
        "blocks.0.fc1.bias",
        "blocks.0.fc1.weight",
        "blocks.0.fc2.bias",
        "blocks.0.fc2.weight",
        "blocks.1.fc1.bias",
        "blocks.1.fc1.weight",
        "blocks.1.fc2.bias",
        "blocks.1.fc2.weight",
        "emb.0.bias",
        "emb.0.weight",
        "emb.2.bias",
        "emb.2.weight",
        "features.freqs",
        "inp.bias",
        "inp.weight",
        "modulation.bias",
        "modulation.weight",
        "out.bias",
        "out.weight",
        "out_norm.bias",
        "out_norm.weight",
    ]
    g = torch.Generator().manual_seed(1)
    x, c = torch.randn(4, 8, generator=g), torch.randn(4, generator=g)
    net = _seeded(0, explicit=True)
    assert sorted(net.state_dict()) == old_keys
    assert net(x, c).double().sum().item() == 0.9747971072793007
    with pytest.raises(ValueError, match="unconditional"):
        net(x, c, torch.zeros(4, dtype=torch.long))
    # a conditional network draws the same weights for everything but its label embedding (made last)
    cond = _seeded(3)
    shared = {k: v for k, v in cond.state_dict().items() if not k.startswith("label_emb")}
    torch.manual_seed(0)
    from spodify.diffusion.denoiser import MLPDenoiser

    plain = MLPDenoiser(d=8, width=16, depth=2, emb_dim=8)
    torch.manual_seed(0)
    cond_raw = MLPDenoiser(d=8, width=16, depth=2, emb_dim=8, num_classes=3)
    for k, v in plain.state_dict().items():
        assert torch.equal(v, cond_raw.state_dict()[k]), k
    assert set(shared) == set(old_keys)


def test_the_label_changes_the_output_and_none_is_the_null_label():
    net = _seeded(3)
    g = torch.Generator().manual_seed(1)
    x, c = torch.randn(6, 8, generator=g), torch.randn(6, generator=g)
    outs = [net(x, c, torch.full((6,), k)) for k in range(4)]
    assert not torch.allclose(outs[0], outs[1]) and not torch.allclose(outs[1], outs[2])
    assert torch.equal(net(x, c), outs[3])  # no labels: the null label (index num_classes)
    assert net.null_label == 3
    mixed = net(x, c, torch.tensor([0, 1, 2, 3, 0, 1]))
    assert torch.allclose(mixed[1], outs[1][1]) and torch.allclose(mixed[3], outs[3][3])
    # through the preconditioning: labels are passed on only when given
    from spodify.diffusion.edm import EDMPrecond

    D = EDMPrecond(net, sigma_data=0.5)
    sigma = torch.full((6,), 0.7)
    assert torch.equal(D(x, sigma), D(x, sigma, torch.full((6,), 3)))
    assert not torch.equal(D(x, sigma), D(x, sigma, torch.zeros(6, dtype=torch.long)))


# ------------------------------------------------------------------ training and generation (phase 2)


def test_label_dropout_rate():
    from spodify.training.conditioning import drop_labels

    labels = torch.randint(0, 3, (200_000,), generator=torch.Generator().manual_seed(0))
    out = drop_labels(labels, 0.1, null_label=3, generator=torch.Generator().manual_seed(1))
    dropped = out == 3
    assert abs(dropped.float().mean().item() - 0.1) < 0.004  # 6 standard errors
    assert torch.equal(out[~dropped], labels[~dropped])  # the rest keep their label
    assert drop_labels(labels, 0.0, 3) is labels  # p = 0: nothing drawn, nothing changed


def _conditional_generator(num_classes: int = 3, with_guide: bool = False):
    from spodify.diffusion.denoiser import MLPDenoiser
    from spodify.diffusion.edm import EDMPrecond
    from spodify.diffusion.generator import Generator
    from spodify.diffusion.normalize import AlphaNormalizer

    torch.manual_seed(0)

    def net(width):
        n = EDMPrecond(MLPDenoiser(d=6, width=width, depth=2, emb_dim=16, num_classes=num_classes), sigma_data=0.7)
        for p in n.parameters():  # untrained nets output 0: give them weights so the labels matter
            torch.nn.init.normal_(p, std=0.2)
        return n

    norm = AlphaNormalizer(np.zeros(6), np.ones(6))
    info = {"categories": ["a", "b", "c"][:num_classes], "category_counts": [10, 30, 60][:num_classes]}
    return Generator(net(32), norm, {"num_steps": 6}, info, guide=net(8) if with_guide else None, guidance=1.0)


@pytest.mark.parametrize("mode", ["cfg", "autoguidance"])
def test_guidance_at_weight_one_is_the_conditional_model(mode):
    gen = _conditional_generator(with_guide=True)
    gen.set_guidance(None, mode=mode)
    z = torch.randn(5, 6, generator=torch.Generator().manual_seed(2))
    labels = torch.tensor([0, 1, 2, 1, 0])
    plain = gen.sample_alpha(z, guidance=1.0, class_labels=labels)
    guided = gen.sample_alpha(z, guidance=2.5, class_labels=labels)
    assert not np.allclose(plain, guided)
    # w = 1: the conditional network alone, bit for bit, whatever the mode
    from spodify.diffusion.generator import Labelled
    from spodify.diffusion.sampling import sample

    direct = gen.normalizer.denormalize(sample(Labelled(gen.net, labels), z, num_steps=6).numpy())
    np.testing.assert_array_equal(plain, direct)
    # the category changes the samples; a name and an index are the same request
    np.testing.assert_array_equal(gen.sample_alpha(z, class_labels="b"), gen.sample_alpha(z, class_labels=1))
    assert not np.allclose(gen.sample_alpha(z, class_labels="a"), gen.sample_alpha(z, class_labels="c"))


def test_cfg_is_the_null_label_extrapolated():
    from spodify.diffusion.generator import Labelled

    gen = _conditional_generator()
    gen.set_guidance(None, mode="cfg")
    x, sigma = torch.randn(4, 6, dtype=torch.float64), torch.tensor(0.8, dtype=torch.float64)
    labels = torch.tensor([0, 1, 2, 0])
    D = gen.denoiser(3.0, labels)
    cond = Labelled(gen.net, labels)(x.float(), sigma.expand(4).float()).double()
    null = Labelled(gen.net, torch.full((4,), 3))(x.float(), sigma.expand(4).float()).double()
    torch.testing.assert_close(D(x, sigma), null + 3.0 * (cond - null), rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="needs a guide"):
        gen.set_guidance(2.0, mode="autoguidance")  # no guide network in this run


def test_the_mixture_follows_the_training_proportions():
    gen = _conditional_generator()
    labels = gen.mixture_labels(20_000, seed=0)
    share = torch.bincount(labels, minlength=3).double() / 20_000
    torch.testing.assert_close(share, torch.tensor([0.1, 0.3, 0.6], dtype=torch.float64), atol=0.015, rtol=0)
    assert torch.equal(gen.mixture_labels(50, seed=4), gen.mixture_labels(50, seed=4))
    with pytest.raises(ValueError, match="a, b, c"):
        gen.category_index("lamps")


def test_conditional_training_step_uses_labels_and_dropout(tmp_path):
    """A conditional SpoDifyModule trains on (α̂, label) batches; the checkpoint info keeps the categories."""
    from omegaconf import OmegaConf

    from spodify.config import TrainConfig
    from spodify.training.conditioning import with_class_labels
    from spodify.training.datamodule import SpectralDataModule
    from spodify.training.module import SpoDifyModule

    art = make_synthetic_artifact(tmp_path / "a", n_fit=24, n_heldout=6, categories=["x", "y", "z"])
    cfg = OmegaConf.structured(TrainConfig(d=6, artifact_dir=str(art.root)))
    cfg.model.width, cfg.model.emb_dim, cfg.guide.model.width, cfg.guide.model.emb_dim = 32, 16, 8, 16
    cfg = with_class_labels(cfg)  # auto: an artifact with several categories
    assert cfg.model.num_classes == 3 and cfg.guide.model.num_classes == 3
    dm = SpectralDataModule(d=6, batch_size=8, artifact_dir=art.root)
    dm.setup("fit")
    module = SpoDifyModule.from_config(cfg)
    module.set_data_stats(dm.normalizer, dm.sigma_data, dm.label_info())
    batch = next(iter(dm.train_dataloader()))
    loss = module.training_step(batch, 0)
    loss.backward()
    assert module.net.model.label_emb.weight.grad is not None and module.guide.model.label_emb.weight.grad is not None
    gen = module.generator()
    assert gen.categories == ["x", "y", "z"] and gen.num_classes == 3
    assert gen.sample_alpha(torch.randn(4, 6), num_steps=3, class_labels="y").shape == (4, 6)
    # an unconditional config on one-category data stays unconditional (num_classes 0)
    art1 = make_synthetic_artifact(tmp_path / "b", n_fit=24, n_heldout=6)
    cfg1 = with_class_labels(OmegaConf.structured(TrainConfig(d=6, artifact_dir=str(art1.root))))
    assert cfg1.model.num_classes == 0


# ------------------------------------------------------------------------- evaluation per category


def test_per_category_references_are_split_by_label():
    from spodify.pipeline.evaluate_categories import split_references

    ids = [f"s{i}" for i in range(10)]
    labels = np.array([0, 1, 2, 0, 1, 2, 0, 1, 2, 0])
    refs = split_references(ids, labels, 3)
    assert refs == {0: ["s0", "s3", "s6", "s9"], 1: ["s1", "s4", "s7"], 2: ["s2", "s5", "s8"]}
    assert split_references(ids, labels, 4, cap=2) == {0: ["s0", "s3"], 1: ["s1", "s4"], 2: ["s2", "s5"], 3: []}


def test_the_nearest_reference_classifier_on_spheres_and_boxes():
    """Samples asked for as spheres / boxes land nearest to the references of their own kind, except the
    boxes deliberately drawn as spheres: 100 % and 50 %."""
    from spodify.metrics.categories import category_accuracy, classify_samples

    rng = np.random.default_rng(0)

    def sphere(n=256):
        v = rng.standard_normal((n, 3))
        return (0.5 * v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)

    def box(n=256):
        p = rng.uniform(-0.5, 0.5, (n, 3))
        ax = rng.integers(0, 3, n)
        p[np.arange(n), ax] = np.sign(rng.standard_normal(n)) * 0.5
        return p.astype(np.float32)

    refs = np.stack([sphere() for _ in range(4)] + [box() for _ in range(4)])
    ref_labels = [0] * 4 + [1] * 4
    samples = np.stack([sphere() for _ in range(4)] + [box(), box(), sphere(), sphere()])
    asked = [0] * 4 + [1] * 4
    out = classify_samples(samples, asked, refs, ref_labels, ["sphere", "box"], progress=False)
    assert out["landed"] == [0, 0, 0, 0, 1, 1, 0, 0]
    assert out["per_category"] == {"sphere": 100.0, "box": 50.0} and out["accuracy"] == 75.0
    assert out["confusion"] == [[4, 0], [2, 2]]
    assert category_accuracy([0, 0], [0, 1], ["a", "b", "c"])["per_category"]["c"] is None
