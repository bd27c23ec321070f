"""Typed result rows: RunRow (results.json) and CellRow (the store) are the one list of columns,
and rows written before a column existed load with its default."""

import math

import pandas as pd
import pytest

from misreward import pipeline
from misreward.errors import MisrewardError
from misreward.evaluation.rows import CellRow, RunRow
from misreward.evaluation.table import COLUMNS, STOCHASTIC_COLUMNS
from misreward.studies import STUDIES, build_cells, store
from misreward.studies.runner import cell_row

# A row of results.json as pipeline.run wrote it before the sampled-action and objective columns.
OLD_RUN_ROW = {"feature_set": "full", "seed": 0, "train_acc": 0.9, "val_acc": 0.8, "test_acc": 0.95, "learned_pref": 3.0,
               "learned_gt": 1.0, "true_pref": -30.0, "true_gt": -5.0, "success_pref": 0.0, "success_gt": 0.9,
               "random_return": -40.0, "mislabel_rate": 0.0, "stages": {"dataset": "d", "reward": "r"}}
# The store's columns that rows written before them lack.
NEWER = ["data_source", "kl_penalty", "iterations", "objective_pref", "objective_gt", "history",
         *(k for k, _ in STOCHASTIC_COLUMNS)]


def test_run_row_reads_an_old_row_and_writes_what_it_read():
    row = RunRow.from_dict(OLD_RUN_ROW)
    assert math.isnan(row.objective_pref) and math.isnan(row.true_pref_stoch) and row.history is None
    assert RunRow.from_dict(row.to_dict()) == row and "history" not in row.to_dict()  # offline: no rounds
    assert {k: v for k, v in row.to_dict().items() if k in OLD_RUN_ROW} == OLD_RUN_ROW
    assert math.isnan(RunRow.from_dict({**OLD_RUN_ROW, "true_gt": None}).true_gt)  # JSON null
    with pytest.raises(MisrewardError, match="unknown fields tru_pref"):
        RunRow.from_dict({**OLD_RUN_ROW, "tru_pref": 1.0})
    with pytest.raises(MisrewardError, match="lacks seed"):
        RunRow.from_dict({k: v for k, v in OLD_RUN_ROW.items() if k != "seed"})


def test_table_and_store_columns_come_from_the_rows():
    assert [k for k, _ in COLUMNS][:3] == ["train_acc", "val_acc", "test_acc"] and len(COLUMNS) == 9
    assert ("true_pref_stoch", "True PREF (sampled)") in STOCHASTIC_COLUMNS
    metrics = CellRow.metric_columns()
    assert metrics[:len(RunRow.metrics())] == [c.name for c in RunRow.metrics()]  # the run's, then the cell's own
    assert {"objective_pref", "recovered_fraction", "misidentified", "epic_rl_high", "seconds"} <= set(metrics)
    assert {"data_source", "kl_penalty", "iterations", "factors"} <= set(CellRow.config_columns())
    assert set(NEWER) <= set(CellRow.columns())


def test_store_rows_written_before_a_column_existed_load_with_its_default(tmp_path):
    cells = build_cells(STUDIES["noise"], "quick", task="reacher")[:2]
    new = cell_row(cells[0], RunRow.from_dict({**OLD_RUN_ROW, "objective_pref": 2.0}), None, 3.0, "runs/x")
    record = new.record()
    assert list(record)[:len(CellRow.config_columns())] == CellRow.config_columns() and record["objective_pref"] == 2.0
    store.write_row(tmp_path, "noise", cells[0].key, new)
    old = {k: v for k, v in cell_row(cells[1], RunRow.from_dict(OLD_RUN_ROW), None, 3.0, "runs/y").record().items()
           if k not in NEWER}
    pd.DataFrame([old]).to_parquet(tmp_path / "results" / "noise" / f"{cells[1].key}.parquet", index=False)
    df = store.load_results(tmp_path)
    assert set(CellRow.columns()) <= set(df.columns)
    df = df.set_index("cell")
    was = df.loc[cells[1].key]
    assert (was["data_source"], was["kl_penalty"], was["iterations"], was["history"]) == ("noise", 0.0, 0, "[]")
    assert math.isnan(was["objective_pref"]) and math.isnan(was["true_pref_stoch"])
    assert df.loc[cells[0].key, "objective_pref"] == 2.0 and bool(was["misidentified"]) is True
    only_old = tmp_path / "old"
    (only_old / "results" / "noise").mkdir(parents=True)
    pd.DataFrame([old]).to_parquet(only_old / "results" / "noise" / "a.parquet", index=False)
    assert store.load_results(only_old).loc[0, "data_source"] == "noise"  # no newer file to borrow the column from
    (tmp_path / "empty").mkdir()
    assert list(store.load_results(tmp_path / "empty").columns) == CellRow.columns()


def test_pipeline_config_defaults_are_the_store_defaults():
    cfg, defaults = pipeline.PipelineConfig(), CellRow.defaults()
    assert (defaults["data_source"], defaults["kl_penalty"], defaults["iterations"]) == (cfg.data_source, cfg.kl_penalty, cfg.iterations)
