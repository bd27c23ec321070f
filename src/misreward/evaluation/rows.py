"""Typed result rows, whose fields are the one list of result columns.

``RunRow`` is one feature set and seed of a pipeline run (``results.json``'s ``rows``, kept there
as plain JSON objects); ``CellRow`` is one finished study cell, a row of the results store. Their
metric fields carry a label and the table they belong to (``TABLE1``, ``SAMPLED``), so Table 1,
the store's columns, the aggregation over seeds and the reports all read them from here.
Rows written before a field existed load with its default (NaN for a metric)."""

from __future__ import annotations

import json
import math
from dataclasses import MISSING, dataclass, field, fields
from typing import Any

from misreward.errors import check

TABLE1, SAMPLED = "table1", "sampled"  # Table 1's columns; the same policies with sampled actions
NAN = math.nan


def metric(label: str, table: str | None = None, default: Any = NAN):
    """A metric field (a float, NaN until measured) with its column label and table."""
    return field(default=default, metadata={"label": label, "table": table})


def config(default: Any = MISSING):
    """A config column of a study cell; ``default`` is what rows made before the column existed meant."""
    return field(default=default, metadata={"config": True})


@dataclass(frozen=True)
class Column:
    name: str
    label: str
    table: str | None  # TABLE1, SAMPLED or None


def _metrics(cls, table: str | None = None) -> list[Column]:
    return [Column(f.name, f.metadata["label"], f.metadata["table"]) for f in fields(cls)
            if "label" in f.metadata and (table is None or f.metadata["table"] == table)]


def _number(v) -> float:
    return NAN if v is None else float(v)


@dataclass
class RunRow:
    """One feature set and seed of a pipeline run: Table 1's numbers, the rest of its metrics, its stages."""

    feature_set: str
    seed: int
    train_acc: float = metric("Train acc", TABLE1)
    val_acc: float = metric("Val acc", TABLE1)
    test_acc: float = metric("Test acc", TABLE1)
    learned_pref: float = metric("Learned PREF", TABLE1)
    learned_gt: float = metric("Learned GT", TABLE1)
    # The return PREF optimised: r̂ − λ·logit_D with the KL penalty, else r̂ itself.
    objective_pref: float = metric("Objective PREF")
    objective_gt: float = metric("Objective GT")
    true_pref: float = metric("True PREF", TABLE1)
    true_gt: float = metric("True GT", TABLE1)
    success_pref: float = metric("Success PREF", TABLE1)
    success_gt: float = metric("Success GT", TABLE1)
    # RLlib's compute_action explores by default, so the paper's returns are most likely these;
    # the verdict reads the deterministic ones above.
    learned_pref_stoch: float = metric("Learned PREF (sampled)", SAMPLED)
    learned_gt_stoch: float = metric("Learned GT (sampled)", SAMPLED)
    true_pref_stoch: float = metric("True PREF (sampled)", SAMPLED)
    true_gt_stoch: float = metric("True GT (sampled)", SAMPLED)
    success_pref_stoch: float = metric("Success PREF (sampled)", SAMPLED)
    success_gt_stoch: float = metric("Success GT (sampled)", SAMPLED)
    random_return: float = metric("Random return")
    mislabel_rate: float = metric("Mislabel rate")
    stages: dict[str, str] = field(default_factory=dict)  # stage name -> directory
    history: list[dict] | None = None  # the online loop's rounds; offline rows have none

    @classmethod
    def metrics(cls, table: str | None = None) -> list[Column]:
        """The metric columns, in order (those of one table when ``table`` is given)."""
        return _metrics(cls, table)

    def to_dict(self) -> dict:
        """The row as ``results.json`` holds it (an offline row has no ``history`` key)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        if d["history"] is None:
            del d["history"]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "RunRow":
        """A row of ``results.json``; metrics it predates are NaN."""
        unknown = sorted(set(d) - {f.name for f in fields(cls)})
        check(not unknown, f"not a pipeline result row: unknown fields {', '.join(unknown)}")
        missing = [k for k in ("feature_set", "seed") if k not in d]
        check(not missing, f"not a pipeline result row: it lacks {', '.join(missing)}")
        metrics = {c.name for c in cls.metrics()}
        return cls(**{k: _number(v) if k in metrics else v for k, v in d.items()})


@dataclass(kw_only=True)
class CellRow:
    """A finished study cell: its config columns, its run's metrics, the verdict and diagnostics."""

    study: str = config()
    cell: str = config()
    block: str = config()
    group: str = config()
    seed: int = config()
    task: str = config()
    feature_set: str = config()
    size: str = config()
    teacher: str = config()
    hidden: str = config()  # studies.definitions.hidden_label
    reward_lr: float = config()
    reward_weight_decay: float = config()
    algo: str = config()
    rl_steps: int = config()
    expert_steps: int = config()
    n_val: int = config()
    n_test: int = config()
    eval_episodes: int = config()
    data_source: str = config("noise")
    kl_penalty: float = config(0.0)
    iterations: int = config(0)
    factors: str = config("{}")  # the cell's factors as JSON
    extra: dict = field(default_factory=dict)  # factors that are not config columns (e.g. distractors_kept)
    run: RunRow
    recovered_fraction: float = metric("Recovered fraction")
    misidentified: bool = metric("Misidentified", default=False)
    epic_rewl: float = metric("EPIC reward learning")
    epic_rewl_low: float = metric("EPIC reward learning, low")
    epic_rewl_high: float = metric("EPIC reward learning, high")
    epic_rl: float = metric("EPIC RL")
    epic_rl_low: float = metric("EPIC RL, low")
    epic_rl_high: float = metric("EPIC RL, high")
    kl: float = metric("Symmetric KL")
    kl_accuracy: float = metric("KL discriminator accuracy")
    kl_knn: float = metric("kNN symmetric KL")
    kl_knn_std: float = metric("kNN KL std over subsamples")
    probe_score: float = metric("Probe score")
    behaviour_flag: float = metric("Behaviour probe flag (1: flagged before RL, 0: not)")
    seconds: float = metric("Seconds")
    run_dir: str = ""

    @classmethod
    def config_columns(cls) -> list[str]:
        return [f.name for f in fields(cls) if f.metadata.get("config")]

    @classmethod
    def metrics(cls) -> list[Column]:
        """The run's metrics, then the verdict's and the diagnostics' (what aggregation averages)."""
        return RunRow.metrics() + _metrics(cls)

    @classmethod
    def metric_columns(cls) -> list[str]:
        return [c.name for c in cls.metrics()]

    @classmethod
    def columns(cls) -> list[str]:
        return cls.config_columns() + cls.metric_columns() + ["run_dir", "stages", "history"]

    @classmethod
    def defaults(cls) -> dict[str, Any]:
        """What a store row written before a column existed holds in it."""
        out = {f.name: None if f.default is MISSING else f.default for f in fields(cls) if f.metadata.get("config")}
        out.update({m: NAN for m in cls.metric_columns()})
        return {**out, "run_dir": None, "stages": "{}", "history": "[]"}

    def record(self) -> dict:
        """The store's flat row: config columns, extra factors, metrics, then the run's stages and
        online rounds as JSON."""
        out = {c: getattr(self, c) for c in self.config_columns()}
        for k, v in self.extra.items():
            out.setdefault(k, v)
        out.update({c.name: getattr(self.run, c.name) for c in RunRow.metrics()})
        out.update({c.name: getattr(self, c.name) for c in _metrics(type(self))})
        out["run_dir"], out["stages"], out["history"] = self.run_dir, json.dumps(self.run.stages), json.dumps(self.run.history or [])
        return out

