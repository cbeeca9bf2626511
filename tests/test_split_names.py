"""The reference splits evaluate.py accepts are the artifact's reference splits."""

from spodify.config import EVALUATE_SPLITS
from spodify.encoder.artifact import REFERENCE_SPLITS, SPLITS


def test_evaluate_splits_are_the_artifacts_reference_splits():
    assert set(EVALUATE_SPLITS) == set(REFERENCE_SPLITS) and set(REFERENCE_SPLITS) < set(SPLITS)
    assert EVALUATE_SPLITS[0] == "test"  # the default a table reports
