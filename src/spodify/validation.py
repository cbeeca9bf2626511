"""Start-up validation of a composed config, and the counts it checks against.

`validate_config(cfg, kind)` checks every choice against its allowed values and every size against
its range before any work (a typo such as encoder.limiter=tanhh or d=0 fails at once, not after
encoding a data set); the schemas and their defaults are in `spodify.config`.
`training_candidates`, `fit_count`, `known_num_shapes`: how many shapes each split gets, counted
once here (`spodify.pipeline.prepare` splits by the same rule).
"""

from __future__ import annotations

from typing import Any, Optional

import pywt

from spodify.config import (
    ALPHA_NORMALIZATIONS,
    BASELINE_GENERATORS,
    BASIS_MODES,
    CONDITIONING_GUIDANCE,
    DATA_SOURCES,
    DEFAULT_SELECT_N,
    EMBEDDINGS,
    EMD_METHODS,
    EVALUATE_SPLITS,
    FAMILIES,
    GENERATE_MODES,
    INTERPOLATE_SPACES,
    LIMITERS,
    MESH_FORMATS,
    MIN_RESOLUTION,
    MODELNET_SPLITS,
    POINTCLOUD_NORMALIZATIONS,
    SELECT_MODES,
    SELECT_QUOTAS,
    STORE_PROJECTED,
    TRAIN_ROWS,
    cfg_value,
)


def training_candidates(num_shapes: int, validation_fraction: float, test_fraction: float) -> int:
    """Of `num_shapes` shapes, how many are left to fit the basis (and train on) after the
    validation and test splits.

    The one place that counts them: `spodify.pipeline.prepare.split_ids` holds out
    round(validation_fraction · n) + round(test_fraction · n) shapes, `validate_config` checks
    select_n and d against the rest before any mesh is encoded (meshes that fail to encode only
    lower the count).
    """
    n = int(num_shapes)
    return n - int(round(float(validation_fraction) * n)) - int(round(float(test_fraction) * n))


def _fractions(data: Any) -> tuple[float, float]:
    """(data.validation_fraction, data.test_fraction), 0 where unset."""
    return float(cfg_value(data, "validation_fraction", 0.0)), float(cfg_value(data, "test_fraction", 0.0))


def _held_out_words(vf: float, tf: float, held: int) -> str:
    return f"data.validation_fraction={vf} and data.test_fraction={tf} hold out {held}"


def known_num_shapes(data: Any) -> Optional[int]:
    """The number of source shapes a DataConfig gives, when it is known without listing files
    (procedural data: num_shapes, capped by max_shapes); None for the mesh-folder sources."""
    source = cfg_value(data, "source")
    if source == "multi" and not list(cfg_value(data, "roots", []) or []):
        families = list(cfg_value(data, "families", []) or [])
        n = cfg_value(data, "num_shapes")
        if not families or not isinstance(n, int) or isinstance(n, bool):
            return None
        return n * len(families)  # max_shapes caps each family (spodify.data.sources.multi_sources)
    if source != "procedural":
        return None
    n, cap = cfg_value(data, "num_shapes"), cfg_value(data, "max_shapes")
    if not isinstance(n, int) or isinstance(n, bool):
        return None
    return min(n, int(cap)) if isinstance(cap, int) and not isinstance(cap, bool) and cap > 0 else n


def fit_count(data: Any, n_candidates: int) -> int:
    """How many of `n_candidates` training candidates fit the basis: all of them (select=all),
    data.select_n (random | cluster), or with select_n null min(data.select_n_max, n_candidates).
    An explicit select_n is returned as given, even above n_candidates (validate_config says so)."""
    if cfg_value(data, "select", "all") == "all":
        return int(n_candidates)
    n = cfg_value(data, "select_n")
    return min(select_n_cap(data), int(n_candidates)) if n is None else int(n)


def select_n_cap(data: Any) -> int:
    """data.select_n_max: how many fit rows select_n=null selects at most (DEFAULT_SELECT_N when unset)."""
    return int(cfg_value(data, "select_n_max", DEFAULT_SELECT_N))


def select_n_problem(data: Any, n_shapes: int) -> Optional[str]:
    """The sentence saying why data.select_n cannot be met with `n_shapes` source shapes, or None."""
    if cfg_value(data, "select", "all") == "all":
        return None
    vf, tf = _fractions(data)
    n_cand = training_candidates(n_shapes, vf, tf)
    n = cfg_value(data, "select_n")
    if n is None or int(n) <= n_cand:
        return None
    return (
        f"data.select_n={n} exceeds the {n_cand} training candidates ({n_shapes} shapes, "
        f"{_held_out_words(vf, tf, n_shapes - n_cand)}): set data.select_n <= {n_cand}, or data.select_n=null "
        f"(min(data.select_n_max={select_n_cap(data)}, every candidate)), or raise data.num_shapes"
    )


def d_fit_problem(d: int, data: Any, encoder: Any, n_shapes: int) -> Optional[str]:
    """The sentence saying why d cannot fit the basis of `n_shapes` source shapes, or None.

    The basis rank is at most min(fit_count, encoder.max_rank) (`spodify.pipeline.prepare.fit_rank_bound`).
    """
    vf, tf = _fractions(data)
    n_cand = training_candidates(n_shapes, vf, tf)
    n_fit = min(fit_count(data, n_cand), n_cand)
    max_rank = int(cfg_value(encoder, "max_rank", DEFAULT_SELECT_N))
    bound = max(0, min(n_fit, max_rank))
    d = int(d)
    if d <= bound:
        return None
    why = f"data '{cfg_value(data, 'name', '?')}' has {n_shapes} shapes; {_held_out_words(vf, tf, n_shapes - n_cand)}"
    select, select_n = cfg_value(data, "select", "all"), cfg_value(data, "select_n")
    if d > max_rank:
        fix = f"raise encoder.max_rank to >= {d}"
    elif select != "all" and select_n is not None and int(select_n) < d:
        fix = f"raise data.select_n to >= {d}"
    elif select != "all" and select_n is None and d > select_n_cap(data):
        fix = f"set data.select_n >= {d} (null selects at most data.select_n_max={select_n_cap(data)})"
    elif cfg_value(data, "source") == "procedural":
        need = d
        while training_candidates(need, vf, tf) < d:
            need += 1
        fix = f"set data.num_shapes >= {need}"
    else:
        fix = "add meshes or lower data.validation_fraction / data.test_fraction"
    return (
        f"d={d} exceeds the largest possible basis rank {bound}: {why}, the basis is fitted on the rest "
        f"(encoder.max_rank={max_rank}). Choose d <= {bound}, or {fix}."
    )


class ConfigError(ValueError):
    """A composed config with values no run can use; the message lists every bad key."""


class _Checks:
    def __init__(self, cfg: Any) -> None:
        self.cfg, self.problems = cfg, []

    def has(self, key: str) -> bool:
        head, _, last = key.rpartition(".")
        node = cfg_value(self.cfg, head) if head else self.cfg
        if node is None:
            return False
        try:
            return last in node
        except TypeError:
            return hasattr(node, last)

    def choice(self, key: str, allowed: Any) -> None:
        if self.has(key):
            v = cfg_value(self.cfg, key)
            v = getattr(v, "value", v)  # enums
            if v not in tuple(allowed):
                self.problems.append(f"{key}={v!r} is not one of: {', '.join(map(str, allowed))}")

    def dotted_name(self, key: str) -> None:
        """A `_target_`: an importable-looking module.attribute path (imported when the run builds it)."""
        if self.has(key):
            v = cfg_value(self.cfg, key)
            if not isinstance(v, str) or not all(p.isidentifier() for p in v.split(".")) or "." not in v:
                self.problems.append(f"{key}={v!r} must be a dotted name such as torch.optim.AdamW")

    def number(
        self,
        key: str,
        lo: float | None = None,
        hi: float | None = None,
        *,
        lo_open: bool = False,
        hi_open: bool = False,
        optional: bool = False,
        integer: bool = False,
    ) -> None:
        if not self.has(key):
            return
        v = cfg_value(self.cfg, key)
        if v is None and optional:
            return
        kind = "an integer" if integer else "a number"
        if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not float(v).is_integer()):
            self.problems.append(f"{key}={v!r} must be {kind}")
            return
        bad = (lo is not None and (v <= lo if lo_open else v < lo)) or (
            hi is not None and (v >= hi if hi_open else v > hi)
        )
        if bad:
            left = "(" if lo_open else "["
            right = ")" if hi_open else "]"
            rng = f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{right}"
            self.problems.append(f"{key}={v!r} is outside the allowed range {rng}")


def _check_data(c: _Checks) -> None:
    c.choice("data.source", DATA_SOURCES)
    if cfg_value(c.cfg, "data.source") == "procedural":
        c.choice("data.family", FAMILIES)
        c.number("data.num_shapes", 1, integer=True)
    if cfg_value(c.cfg, "data.source") == "multi":
        families = list(cfg_value(c.cfg, "data.families", []) or [])
        roots = list(cfg_value(c.cfg, "data.roots", []) or [])
        if not families and not roots:
            c.problems.append(
                "data.source=multi needs data.families (procedural families) and/or data.roots (folders), one category each"
            )
        bad = [f for f in families if f not in FAMILIES]
        if bad:
            c.problems.append(
                f"data.families={families!r}: {', '.join(map(repr, bad))} not one of: {', '.join(FAMILIES)}"
            )
        if len(set(families)) != len(families):
            c.problems.append(f"data.families={families!r} names a family twice")
        if families:
            c.number("data.num_shapes", 1, integer=True)
    if c.has("data.select_quota"):
        c.choice("data.select_quota", SELECT_QUOTAS)
    c.choice("data.select", SELECT_MODES)
    if cfg_value(c.cfg, "data.select") in ("random", "cluster"):
        c.number("data.select_n", 1, optional=True, integer=True)
        if c.has("data.select_n_max"):
            c.number("data.select_n_max", 1, integer=True)
    c.number("data.select_points", 1, integer=True)
    c.number("data.select_eigenpairs", 1, integer=True)
    bw = cfg_value(c.cfg, "data.select_bandwidth") if c.has("data.select_bandwidth") else "knn"
    if bw not in ("knn", "median"):
        c.number("data.select_bandwidth", 0.0, lo_open=True)
    c.choice("data.split", MODELNET_SPLITS)
    c.number("data.validation_fraction", 0.0, 1.0, hi_open=True)
    c.number("data.test_fraction", 0.0, 1.0, hi_open=True)
    vf, tf = cfg_value(c.cfg, "data.validation_fraction"), cfg_value(c.cfg, "data.test_fraction")
    if isinstance(vf, (int, float)) and isinstance(tf, (int, float)) and 0 <= vf < 1 and 0 <= tf < 1 and vf + tf >= 1.0:
        c.problems.append(
            f"data.validation_fraction={vf!r} + data.test_fraction={tf!r} must stay below 1: "
            f"no shape would be left to fit the basis"
        )
    c.number("data.max_shapes", 1, optional=True, integer=True)
    n = _valid_num_shapes(c)
    if n is not None:  # procedural: the counts are known before any mesh is made
        vf, tf = _fractions(cfg_value(c.cfg, "data"))
        if training_candidates(n, vf, tf) < 1:
            c.problems.append(
                f"{_held_out_words(vf, tf, n)}: all {n} shapes of data.num_shapes, none is left to fit "
                f"the basis; lower the fractions or raise data.num_shapes"
            )
        elif (why := select_n_problem(cfg_value(c.cfg, "data"), n)) is not None:
            c.problems.append(why)


def _valid_num_shapes(c: _Checks) -> Optional[int]:
    """known_num_shapes of cfg.data, when the settings the counts depend on are valid themselves
    (their own checks report them otherwise)."""
    data = cfg_value(c.cfg, "data")
    if data is None:
        return None
    n, sel_n = cfg_value(data, "num_shapes"), cfg_value(data, "select_n")
    vf, tf = cfg_value(data, "validation_fraction", 0.0), cfg_value(data, "test_fraction", 0.0)
    if not (
        _is_number(n)
        and float(n).is_integer()
        and n >= 1
        and all(_is_number(f) and 0 <= f < 1 for f in (vf, tf))
        and vf + tf < 1
    ):
        return None
    if sel_n is not None and not (_is_number(sel_n) and float(sel_n).is_integer() and sel_n >= 1):
        return None
    cap = cfg_value(data, "select_n_max", DEFAULT_SELECT_N)
    if not (_is_number(cap) and float(cap).is_integer() and cap >= 1):
        return None
    return known_num_shapes(data)


def _check_d_fits(c: _Checks) -> None:
    """d against the largest basis rank the data + encoder can give (procedural data, or encoder.max_rank)."""
    d, max_rank = cfg_value(c.cfg, "d"), cfg_value(c.cfg, "encoder.max_rank")
    if not (isinstance(d, int) and isinstance(max_rank, int) and d >= 1 and max_rank >= 1) or isinstance(d, bool):
        return
    n = _valid_num_shapes(c)
    if n is not None and training_candidates(n, *_fractions(cfg_value(c.cfg, "data"))) < 1:
        return  # _check_data says so
    if n is not None:
        why = d_fit_problem(d, cfg_value(c.cfg, "data"), cfg_value(c.cfg, "encoder"), n)
        if why is not None:
            c.problems.append(why)
    elif d > max_rank:
        c.problems.append(
            f"d={d} exceeds encoder.max_rank={max_rank}, the most singular vectors the basis keeps: "
            f"choose d <= {max_rank} or raise encoder.max_rank to >= {d}"
        )


def _check_encoder(c: _Checks) -> None:
    c.number("encoder.resolution", MIN_RESOLUTION, integer=True)
    c.number("encoder.pad", 0.0, 0.5, hi_open=True)
    c.choice("encoder.limiter", LIMITERS)
    c.number("encoder.tanh_scale", 0.0, lo_open=True)
    c.number("encoder.clip_value", 0.0, lo_open=True)
    c.choice("encoder.wavelet", pywt.wavelist(kind="discrete"))
    # periodic modes wrap the shape around the box (DESIGN §7); the decoder itself (LowpassIDWT) handles every mode
    c.choice("encoder.wavelet_mode", [m for m in pywt.Modes.modes if m not in ("periodic", "periodization")])
    c.number("encoder.max_rank", 1, integer=True)
    c.number("encoder.workers", 0, integer=True)
    c.choice("encoder.store_projected", STORE_PROJECTED)


def _check_sampler(c: _Checks) -> None:
    c.number("sampler.num_steps", 1, integer=True)
    c.number("sampler.sigma_min", 0.0, lo_open=True)
    c.number("sampler.sigma_max", 0.0, lo_open=True)
    lo, hi = cfg_value(c.cfg, "sampler.sigma_min"), cfg_value(c.cfg, "sampler.sigma_max")
    if isinstance(lo, (int, float)) and isinstance(hi, (int, float)) and 0 < hi <= lo:
        c.problems.append(f"sampler.sigma_max={hi!r} must exceed sampler.sigma_min={lo!r}")
    c.number("sampler.rho", 0.0, lo_open=True)
    c.number("sampler.S_churn", 0.0)
    c.number("sampler.S_noise", 0.0)
    c.number("sampler.S_min", 0.0)
    smin, smax = cfg_value(c.cfg, "sampler.S_min"), cfg_value(c.cfg, "sampler.S_max")
    if _is_number(smin) and _is_number(smax) and smin > smax:
        c.problems.append(
            f"sampler.S_min={smin!r} must not exceed sampler.S_max={smax!r} (the σ range where S_churn applies)"
        )


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_interval(c: _Checks, key: str) -> None:
    """An optional [lo, hi] σ interval (generate / evaluate guidance_interval): two numbers, 0 <= lo <= hi."""
    if not c.has(key) or cfg_value(c.cfg, key) is None:
        return
    v = list(cfg_value(c.cfg, key))
    if len(v) != 2 or not all(_is_number(x) or x in ("inf", float("inf")) for x in v):
        c.problems.append(f"{key}={v!r} must be two noise levels [lo, hi]")
        return
    lo, hi = (float(x) for x in v)
    if lo < 0 or lo > hi:
        c.problems.append(f"{key}={v!r} needs 0 <= lo <= hi (guidance applies for lo <= σ <= hi)")


def _check_train(c: _Checks) -> None:
    c.number("d", 1, integer=True)
    c.choice("train_rows", TRAIN_ROWS)
    c.choice("alpha_normalization", ALPHA_NORMALIZATIONS)
    c.number("batch_size", 1, integer=True)
    c.number("num_workers", 0, integer=True)
    c.number("model.width", 1, integer=True)
    c.number("model.depth", 1, integer=True)
    c.number("model.emb_dim", 1, integer=True)
    c.number("model.mlp_ratio", 0.0, lo_open=True)
    c.number("model.dropout", 0.0, 1.0, hi_open=True)
    c.choice("model.embedding", EMBEDDINGS)
    c.choice("guide.enabled", (True, False))
    if c.has("conditioning.enabled"):
        c.choice("conditioning.enabled", (None, True, False))
    c.number("conditioning.label_dropout", 0.0, 1.0, hi_open=True)
    c.choice("conditioning.guidance", CONDITIONING_GUIDANCE)
    c.number("model.num_classes", 0, integer=True)
    c.number("guide.weight", 0.0)
    c.number("guide.sigma_lo", 0.0)
    c.number("guide.sigma_hi", 0.0)
    lo, hi = cfg_value(c.cfg, "guide.sigma_lo"), cfg_value(c.cfg, "guide.sigma_hi")
    if isinstance(lo, (int, float)) and isinstance(hi, (int, float)) and lo > hi:
        c.problems.append(f"guide.sigma_lo={lo!r} must not exceed guide.sigma_hi={hi!r}")
    if cfg_value(c.cfg, "guide.enabled") is True:
        c.number("guide.model.width", 1, integer=True)
        c.number("guide.model.depth", 1, integer=True)
        c.number("guide.model.emb_dim", 1, integer=True)
        c.number("guide.train_steps", 1, integer=True, optional=True)
        c.dotted_name("guide.model._target_")
        gw, gd = cfg_value(c.cfg, "guide.model.width"), cfg_value(c.cfg, "guide.model.depth")
        mw, md = cfg_value(c.cfg, "model.width"), cfg_value(c.cfg, "model.depth")
        if all(isinstance(v, int) and v >= 1 for v in (gw, gd, mw, md)) and gw >= mw and gd >= md:
            c.problems.append(
                f"guide.model (width {gw}, depth {gd}) is not smaller than model (width {mw}, depth {md}): "
                f"autoguidance needs a weaker guide; set guide.model.width lower or guide.enabled=false"
            )
    c.number("loss.lambda", 0.0, 1.0)
    c.choice("loss.basis_mode", BASIS_MODES)
    c.number("loss.P_std", 0.0, lo_open=True)
    c.number("optim.lr", 0.0, lo_open=True)
    c.number("optim.weight_decay", 0.0)
    c.number("scheduler.warmup_steps", 0, integer=True)
    c.number("scheduler.decay_steps", 0, integer=True)
    c.choice("scheduler._partial_", (True,))  # the module calls it with the optimizer
    c.dotted_name("scheduler._target_")
    c.number("optim.grad_clip", 0.0, optional=True)
    c.choice("optim._partial_", (True,))  # the module calls it with the parameters
    c.dotted_name("optim._target_")
    c.dotted_name("model._target_")
    c.number("ema.decay", 0.0, 1.0, hi_open=True)
    c.number("ema.gamma", 0.0, optional=True)
    c.number("ema.update_every", 1, integer=True)
    c.number("monitor.log_every_n_steps", 1, integer=True)
    c.number("monitor.preview_every_n_steps", 0, integer=True)
    c.number("monitor.num_preview_samples", 1, integer=True)
    c.number("monitor.preview_sampler_steps", 1, integer=True)
    c.number("monitor.sigma_bins", 1, integer=True)
    c.number("checkpoint_every_n_steps", 1, integer=True)
    c.number("trainer.max_steps", -1, integer=True)  # -1: no limit (Lightning's convention)
    c.number("trainer.num_nodes", 1, integer=True)
    c.number("trainer.accumulate_grad_batches", 1, integer=True)
    c.number("trainer.val_check_interval", 0, lo_open=True, optional=True)
    steps, warm, decay = (
        cfg_value(c.cfg, "trainer.max_steps"),
        cfg_value(c.cfg, "scheduler.warmup_steps"),
        cfg_value(c.cfg, "scheduler.decay_steps"),
    )
    if all(isinstance(v, int) for v in (steps, warm, decay)) and decay > 0:
        if steps <= 0:
            c.problems.append(
                f"scheduler.decay_steps={decay} needs trainer.max_steps > 0 (the decay ends at max_steps): set both or scheduler.decay_steps=0"
            )
        elif warm + decay > steps:
            c.problems.append(
                f"scheduler.warmup_steps={warm} + scheduler.decay_steps={decay} exceed trainer.max_steps={steps}: "
                f"shorten them or raise trainer.max_steps"
            )


def _check_generate(c: _Checks) -> None:
    c.choice("mode", GENERATE_MODES)
    c.choice("baseline", BASELINE_GENERATORS)
    c.number("d", 1, integer=True)
    c.number("num_samples", 1, integer=True)
    c.number("batch_size", 1, integer=True)
    c.number("max_shapes", 1, optional=True, integer=True)
    c.number("n_points", 1, integer=True)
    c.number("interpolate_steps", 2, integer=True)
    c.choice("interpolate_space", INTERPOLATE_SPACES)
    c.choice("mesh_format", MESH_FORMATS)
    c.number("gallery_max", 0, integer=True)
    c.number("guidance", 0.0, optional=True)
    _check_interval(c, "guidance_interval")
    if c.has("guidance_mode") and cfg_value(c.cfg, "guidance_mode") is not None:
        c.choice("guidance_mode", CONDITIONING_GUIDANCE[1:])


def validate_config(cfg: Any, kind: str) -> None:
    """Check a composed config before any work; raise ConfigError naming each bad key.

    kind: "train" (TrainConfig), "generate" (GenerateConfig) or "evaluate" (EvaluateConfig). Every choice is checked against its allowed
    values and every size or setting against its range, so a typo such as
    encoder.limiter=tanhh or d=0 fails at once, not after encoding a data set.
    Settings whose range depends on another are checked together, each with one sentence
    naming both keys and the fix: data.select_n against the training candidates and d against
    the basis rank (procedural data, known before any encoding; `training_candidates`),
    sampler.sigma_min < sigma_max, S_min <= S_max, guide.sigma_lo <= sigma_hi, the guide smaller
    than the model, scheduler.warmup_steps + decay_steps <= trainer.max_steps, guidance_interval.
    Keys missing from `cfg` are skipped (a partial config from a test or a script).
    """
    c = _Checks(cfg)
    if kind == "train":
        _check_train(c)
        if not cfg_value(cfg, "artifact_dir"):
            _check_data(c)
            _check_encoder(c)
            _check_d_fits(c)
        _check_sampler(c)
    elif kind == "generate":
        _check_generate(c)
        if cfg_value(cfg, "mode") == "reconstruct":  # the basis is built from data + encoder, inputs= or not
            _check_data(c)
            _check_encoder(c)  # not d: reconstruct clips d to the basis rank and says so
        else:
            _check_sampler(c)
    elif kind == "evaluate":
        c.choice("normalization", POINTCLOUD_NORMALIZATIONS)
        c.choice("split", EVALUATE_SPLITS)
        c.number("n_points", 1, integer=True)
        c.number("num_samples", 1, optional=True, integer=True)
        c.number("max_references", 1, optional=True, integer=True)
        c.number("novelty_train", 0, optional=True, integer=True)
        c.number("chamfer_threads", 1, optional=True, integer=True)
        c.number("workers", 1, optional=True, integer=True)
        c.choice("mesh_format", MESH_FORMATS)
        c.number("guidance", 0.0, optional=True)
        _check_interval(c, "guidance_interval")
        if c.has("guidance_mode") and cfg_value(c.cfg, "guidance_mode") is not None:
            c.choice("guidance_mode", CONDITIONING_GUIDANCE[1:])
        c.choice("emd", (True, False))
        c.choice("emd_method", EMD_METHODS)
        c.number("emd_eps", 0.0, lo_open=True)
    else:
        raise ValueError(f"validate_config: kind must be train, generate or evaluate, got {kind!r}")
    if c.problems:
        raise ConfigError(f"invalid {kind} config:\n  " + "\n  ".join(c.problems))


__all__ = [
    "ConfigError",
    "d_fit_problem",
    "fit_count",
    "known_num_shapes",
    "select_n_problem",
    "training_candidates",
    "validate_config",
]
