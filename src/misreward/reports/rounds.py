"""The online loop over its rounds, as a table: test accuracy, true return, success and learned
return per round, from the ``history`` column of an iterative study's rows
(``studies.load_results``). ``figures.rounds_figure`` draws it as the paper's "Training the reward
and policy together iteratively" figure: the mean over seeds per feature set, with GT's true return
and success as dashed lines."""

from __future__ import annotations

import json

import pandas as pd

METRICS = {"test_accuracy": "Test accuracy", "true_return": "True return", "success": "Success",
           "learned_return": "Learned return"}
GT_COLUMNS = {"true_return": "true_gt", "success": "success_gt"}


def history_table(df: pd.DataFrame) -> pd.DataFrame:
    """One row per cell and round (round 0 is the offline reward and PREF policy); cells without
    online rounds contribute none."""
    rows = [{"feature_set": r.feature_set, "seed": r.seed, "round": h["round"], **{m: h[m] for m in METRICS}}
            for r in df.itertuples() for h in json.loads(r.history)]
    return pd.DataFrame(rows, columns=["feature_set", "seed", "round", *METRICS])
