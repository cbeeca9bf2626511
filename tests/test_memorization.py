"""The novelty verdict: where a generator's novelty median sits between copies and new shapes."""

import math

import pytest

from spodify.metrics.memorization import (
    DOES_NOT_COPY,
    FARTHER_THAN_NEW,
    MEMORISES,
    PARTLY_COPIES,
    UNDEFINED,
    novelty_verdict,
)


@pytest.mark.parametrize(
    "model, verdict",
    [(0.5e-3, MEMORISES), (0.8e-3, MEMORISES), (2.0e-3, PARTLY_COPIES), (3.4e-3, DOES_NOT_COPY), (5e-3, DOES_NOT_COPY),
     (6.1e-3, FARTHER_THAN_NEW)],
)
def test_position_between_copies_and_new_shapes(model, verdict):
    """copies 1e-3, new shapes 4e-3: t = log(model / 1e-3) / log(4), thresholds 1/3 and 2/3."""
    got = novelty_verdict(model, 4e-3, 1e-3, copy_label="the oracle's")
    assert got["verdict"] == verdict, got
    assert got["ratio"] == pytest.approx(model / 4e-3)
    if verdict != FARTHER_THAN_NEW:
        assert got["position"] == pytest.approx(math.log(model / 1e-3) / math.log(4.0))
        assert "the oracle's 0.001" in got["sentence"]


def test_the_new_users_folder_reads_as_memorising():
    """The issue's folder of 141 real meshes: samples 0.20x the held-out median, the oracle 0.23x."""
    got = novelty_verdict(0.20, 1.0, 0.23)
    assert got["verdict"] == MEMORISES and got["sentence"].endswith("the model memorises")
    # and the default run's numbers (model 1.20x, oracle's copies 0.72x): it does not copy
    assert novelty_verdict(1.20, 1.0, 0.72)["verdict"] == DOES_NOT_COPY


def test_without_a_copies_point_only_the_ratio_speaks():
    low, high = novelty_verdict(0.2, 1.0), novelty_verdict(0.9, 1.0)
    assert (low["verdict"], high["verdict"]) == (MEMORISES, DOES_NOT_COPY)
    assert low["position"] is None and "no copies reference point" in low["sentence"]
    # a copies point at or above the references' is no reference point either
    assert novelty_verdict(0.9, 1.0, 1.2)["position"] is None


def test_references_that_are_training_shapes_give_no_verdict():
    assert novelty_verdict(0.3, 0.0, 0.1)["verdict"] == UNDEFINED


def test_bad_numbers_are_refused():
    with pytest.raises(ValueError, match="novelty_median"):
        novelty_verdict(float("nan"), 1.0)
    with pytest.raises(ValueError, match="reference_median"):
        novelty_verdict(0.1, -1.0)
