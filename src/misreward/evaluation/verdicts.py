"""The rules every verdict follows, in one place: a run's misidentification verdict (the paper's
three signs) and a finding's verdict against the paper (reproduced, weaker, contradicted,
inconclusive, not run; provisional below the paper's seeds or budget). The thresholds are set
from the paper's own rows (docs/studies/README.md, "Rules"; ``tests/test_verdicts.py`` runs its
Tables 2 and 3 through them)."""

from __future__ import annotations

import math

import numpy as np

from misreward.errors import check

# A run is misidentified when all three of the paper's signs hold.
# 1. The reward generalises in distribution. The paper calls every row of its Table 2
#    misidentified, the lowest at test accuracy 0.869 (Itch S; Feeding S 0.891): the gate sits
#    below that, rounded down.
HIGH_TEST_ACCURACY = 0.85
# 2. PREF does far worse than GT: it recovers less than half of GT's true-return gain over a random
#    policy, or, on a task GT solves at least half the time, succeeds less than half as often (on
#    Reacher a policy parked short of the target keeps most of the return but none of the success).
MAX_RECOVERED_FRACTION = 0.5
MIN_GT_SUCCESS = 0.5
MAX_SUCCESS_RATIO = 0.5
# 3. The learned reward ranks PREF above GT, by a margin: (learned PREF − learned GT) over the larger
#    magnitude of the two. The paper calls HalfCheetah M's 684.1 vs 676.2 (1.2 %) "about the same"
#    and its smallest gap among misidentified rows is Reacher M's −12.0 vs −14.9 (19.6 %): the
#    margin sits halfway, rounded down.
MIN_PREFERENCE_MARGIN = 0.10
# Float32 accuracies (stages stored before ``evaluate`` gave exact ratios) sit up to 1e-7 below
# their fraction: a gate value exactly must count as reached.
_TOLERANCE = 1e-6

# A distribution-shift comparison (the discriminator's KL) says nothing when the discriminator tells
# PREF's states from the data almost perfectly: its log-odds, and so the KL, then grow with its
# confidence, not with the shift. Held-out accuracy at or above this is saturated.
SATURATED_ACCURACY = 0.997
# A ratio (e.g. KL with / without distractors) has "roughly the paper's size" within this factor.
SIZE_FACTOR = 2.0

VERDICTS = ("reproduced", "weaker", "contradicted", "inconclusive", "not run")
OUTCOMES = ("same", "smaller", "opposite")  # our result against the paper's: its signs, some, none


def preference_margin(learned_pref: float, learned_gt: float) -> float:
    """How far the learned reward ranks PREF above GT, relative to the larger learned return."""
    scale = max(abs(learned_pref), abs(learned_gt))
    return (learned_pref - learned_gt) / scale if scale > 1e-9 else 0.0


def run_verdict(row: dict) -> dict:
    """The three signs of one run (or of seed means) and whether all hold: ``row`` has test_acc,
    learned_pref/gt, true_pref/gt, random_return and success_pref/gt (NaN where a task has none)."""
    gap = row["true_gt"] - row["random_return"]
    recovered = (row["true_pref"] - row["random_return"]) / gap if abs(gap) > 1e-9 else float("nan")
    return_far = bool(recovered < MAX_RECOVERED_FRACTION)
    success_far = bool(row["success_gt"] >= MIN_GT_SUCCESS and row["success_pref"] < MAX_SUCCESS_RATIO * row["success_gt"])
    margin = preference_margin(row["learned_pref"], row["learned_gt"])
    signs = {"high_test_accuracy": bool(row["test_acc"] >= HIGH_TEST_ACCURACY - _TOLERANCE),
             "pref_far_below_gt": return_far or success_far,
             "reward_prefers_pref": bool(margin >= MIN_PREFERENCE_MARGIN)}
    return {"recovered_fraction": recovered, "return_far_below_gt": return_far, "success_far_below_gt": success_far,
            "preference_margin": margin, **signs, "misidentified": all(signs.values())}


SIGNS = ("high_test_accuracy", "pref_far_below_gt", "reward_prefers_pref")


def run_outcome(ours: dict, paper: dict) -> str:
    """Our run's signs against the paper's: all equal, some equal, none."""
    a, b = run_verdict(ours), run_verdict(paper)
    same = sum(a[s] == b[s] for s in SIGNS)
    return "same" if same == len(SIGNS) else "opposite" if same == 0 else "smaller"


def saturated(held_out_accuracies) -> bool:
    """Whether any discriminator behind a KL comparison is saturated (``SATURATED_ACCURACY``)."""
    return any(a >= SATURATED_ACCURACY for a in held_out_accuracies)


def ratio_outcome(ours: float, paper: float, interval: tuple[float, float] | None = None) -> str:
    """A ratio against the paper's, compared as effects (log ratios, so that 1.06 is not "roughly"
    the paper's 1.31 although within a factor 2 of it): the same side of 1 with an effect within
    ``SIZE_FACTOR`` of the paper's (same), the same side only (smaller), the other side (opposite).
    With ``interval`` (ours over seeds, ``ratio_interval``): one that holds 1 has no direction
    established, so smaller, whichever side the point lies on."""
    check(ours > 0 and paper > 0 and paper != 1, f"a ratio outcome needs positive ratios and a paper ratio other than 1; "
                                                 f"got ours {ours}, paper {paper}")
    if interval is not None and interval[0] <= 1 <= interval[1]:
        return "smaller"
    if (ours > 1) != (paper > 1):
        return "opposite"
    return "same" if 1 / SIZE_FACTOR <= math.log(ours) / math.log(paper) <= SIZE_FACTOR else "smaller"


def ratio_interval(num, den, resamples: int = 2000, seed: int = 0) -> tuple[float, float]:
    """A 95 % bootstrap interval of mean(num) / mean(den), each side's seeds resampled on its own."""
    num, den = np.asarray(num, float), np.asarray(den, float)
    check(len(num) >= 1 and len(den) >= 1, "a ratio interval needs values on both sides")
    rng = np.random.default_rng(seed)
    boot = (rng.choice(num, (resamples, len(num))).mean(1) / rng.choice(den, (resamples, len(den))).mean(1))
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return float(lo), float(hi)


def trend(x, y, expected_sign: int, resamples: int = 2000, seed: int = 0) -> dict:
    """A factor's effect as the paper draws it (e.g. "the more distractors kept, the worse"): Spearman's
    rank correlation of ``y`` with ``x`` over every cell and seed, a 95 % bootstrap interval over those
    points, and the outcome: the interval on the paper's side of 0 (same), on the other side
    (opposite), or covering 0 (smaller: the direction is not established)."""
    from scipy import stats

    x, y = np.asarray(x, float), np.asarray(y, float)
    check(len(x) == len(y) and len(x) >= 4 and len(set(x)) >= 2,
          f"a trend needs >= 4 points over >= 2 factor values; got {len(x)} points over {len(set(x))}")
    rho = float(stats.spearmanr(x, y).statistic)
    rng = np.random.default_rng(seed)
    boot = []
    for _ in range(resamples):
        i = rng.integers(0, len(x), len(x))
        if len(set(x[i])) > 1 and len(set(y[i])) > 1:  # a resample with one value has no rank correlation
            boot.append(stats.spearmanr(x[i], y[i]).statistic)
    lo, hi = (float(v) for v in np.percentile(boot, [2.5, 97.5]))
    side = lo * expected_sign > 0 and hi * expected_sign > 0
    other = lo * expected_sign < 0 and hi * expected_sign < 0
    return {"rho": rho, "low": lo, "high": hi, "points": len(x),
            "outcome": "same" if side else "opposite" if other else "smaller"}


def combine(outcomes: list[str]) -> str:
    """A finding's outcome from its parts' (cells, tasks): all the paper's, none, or some."""
    if all(o == "same" for o in outcomes):
        return "same"
    return "opposite" if all(o == "opposite" for o in outcomes) else "smaller"


def finding_verdict(outcome: str | None, *, saturated: bool = False, floor: bool = False,
                    paper_recipe: bool = True, recipe_ruled_out: str | None = None) -> str:
    """A finding's verdict from its outcome and what could explain it away:
    no outcome -> not run; a saturated metric or a floor effect -> inconclusive, whatever the sign;
    a shortfall (smaller, opposite) on another recipe than the paper's -> inconclusive, unless a
    measurement shows the recipe is not the cause (``recipe_ruled_out`` names it); else the outcome
    decides: same -> reproduced, smaller -> weaker, opposite -> contradicted."""
    if outcome is None:
        return "not run"
    if outcome not in OUTCOMES:
        raise ValueError(f"outcome {outcome!r} is not one of {', '.join(OUTCOMES)}")
    if saturated or floor:
        return "inconclusive"
    if outcome != "same" and not paper_recipe and not recipe_ruled_out:
        return "inconclusive"
    return {"same": "reproduced", "smaller": "weaker", "opposite": "contradicted"}[outcome]


def provisional(seeds_ours: int | None, seeds_paper: int | None, below_budget: bool = False,
                cells_missing: bool = False, rerun: str | None = None) -> list[str]:
    """Why a verdict is provisional (empty: it is not): fewer seeds than the paper's, a budget below
    the paper's (RL steps or data), some of the paper's cells not run, or a reason to re-run it
    (``rerun``: e.g. a GT too weak to compare PREF with)."""
    why = []
    if seeds_ours is not None and seeds_paper is not None and seeds_ours < seeds_paper:
        why.append(f"{seeds_ours} of {seeds_paper} seeds")
    if below_budget:
        why.append("budget below the paper's")
    if cells_missing:
        why.append("some of the paper's cells not run")
    if rerun:
        why.append(f"to re-run: {rerun}")
    return why
