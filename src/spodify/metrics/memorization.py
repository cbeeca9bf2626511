"""Does a generator copy its training shapes? One verdict from three novelty medians.

Novelty is each sample's Chamfer distance to its nearest training shape (`novelty`). A
median alone says little: its scale depends on the data and the representation. Two
reference points give it one:

* copies: what a generator that copies scores — the oracle's samples (training rows
  decoded through the basis: copies as exact as the representation allows), or, without a
  basis, the training shapes themselves sampled afresh;
* new shapes: the references' own novelty (held-out shapes of the same distribution,
  nearest training shape each).

On a log scale the samples' median sits at position

    t = log(novelty / copies) / log(references / copies)

0 at the copies, 1 at the new shapes. t < 1/3 reads "memorises", t < 2/3 "partly copies",
above that "does not copy"; a median more than 1.5× the references' is "farther than new
shapes" (the samples leave the data: broken or unlike shapes, which 1-NNA and the gallery
show). Without a usable copies point (missing, or not below the references'), only the
ratio to the references is read, and the sentence says the reference point is missing.
"""

from __future__ import annotations

import math
from typing import Optional

__all__ = ["novelty_verdict", "MEMORISES", "PARTLY_COPIES", "DOES_NOT_COPY", "FARTHER_THAN_NEW", "UNDEFINED"]

MEMORISES, PARTLY_COPIES, DOES_NOT_COPY, FARTHER_THAN_NEW = "memorises", "partly copies", "does not copy", "farther than new shapes"
UNDEFINED = "undefined"


def novelty_verdict(novelty_median: float, reference_median: float, copy_median: Optional[float] = None,
                    copy_label: str = "copies'") -> dict:
    """The verdict on a generator's novelty median (squared length units, all three alike).

    Returns ``{"verdict": one of MEMORISES | PARTLY_COPIES | DOES_NOT_COPY | FARTHER_THAN_NEW
    (UNDEFINED when the references' median is 0: they are training shapes),
    "position": t (None without a copies point), "ratio": novelty / reference, "sentence": str}``.
    """
    for name, v in (("novelty_median", novelty_median), ("reference_median", reference_median)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"novelty_verdict: {name} must be a finite number >= 0, got {v!r}")
    if reference_median <= 0:
        return {"verdict": UNDEFINED, "position": None, "ratio": float("nan"),
                "sentence": "the references' novelty median is 0 (they are training shapes): no verdict on copying"}
    ratio = novelty_median / reference_median
    nums = f"novelty median {novelty_median:.3g} against the references' {reference_median:.3g}"
    usable = copy_median is not None and math.isfinite(copy_median) and 0 < copy_median < reference_median
    if ratio > 1.5:
        verdict, t = FARTHER_THAN_NEW, None
        sentence = (f"the samples sit farther from every training shape than new shapes do ({nums}, {ratio:.2f}×): "
                    f"they do not copy, but they leave the data distribution (broken or unlike shapes; see 1-NNA and the gallery)")
    elif usable:
        t = math.log(max(novelty_median, 1e-300) / copy_median) / math.log(reference_median / copy_median)
        nums += f" and {copy_label} {copy_median:.3g}"
        if t < 1 / 3:
            verdict = MEMORISES
            sentence = f"the samples sit as close to training shapes as copies do ({nums}): the model memorises"
        elif t < 2 / 3:
            verdict = PARTLY_COPIES
            sentence = (f"the samples sit between copies and new shapes ({nums}): part of them may be copies "
                        f"(novelty_pairs.png shows the closest)")
        else:
            verdict = DOES_NOT_COPY
            sentence = f"the samples sit as far from training shapes as new shapes from the same distribution do ({nums}): the model does not copy"
    else:
        t = None
        verdict = MEMORISES if ratio < 0.5 else DOES_NOT_COPY
        what = "likely copies" if ratio < 0.5 else "no sign of copying"
        sentence = (f"{nums} ({ratio:.2f}×): {what}; no copies reference point to compare with "
                    f"(score the oracle, baselines=true, for a firmer verdict)")
    return {"verdict": verdict, "position": t, "ratio": ratio, "sentence": sentence}
