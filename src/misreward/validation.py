"""Every setting's type and range, in one table (``RULES``) that the CLI, the API (``pipeline.run``
via ``check_run``), the study runner (``build_cells``) and ``train_reward`` all check before any
work starts. A rule travels with its field's dotted path (``reward.lr``) and its CLI flag, so an
override of a field from any side meets the same constraint and the same one-line error."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

from misreward.errors import MisrewardError, check

SEED_MAX = 2**32 - 1  # numpy's and SB3's seeds are unsigned 32-bit


@dataclass(frozen=True)
class Rule:
    kind: str  # "int" | "number" | "bool"
    low: float | None = None
    high: float | None = None
    low_open: bool = False  # low itself is excluded
    high_open: bool = False
    flag: str = ""  # the CLI flag that sets it, for the message
    each: bool = False  # the value is a sequence; the rule applies to each element
    optional: bool = False  # None is allowed (a default filled in later)

    def describe(self) -> str:
        what = {"int": "an integer", "number": "a finite number", "bool": "true or false"}[self.kind]
        if self.low is not None and self.high is not None:
            return f"{what} in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"
        if self.low is not None:
            return f"{what} {'>' if self.low_open else '>='} {self.low:g}"
        return what

    def ok(self, value: Any) -> bool:
        if self.kind == "bool":
            return isinstance(value, bool)
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return False
        if self.kind == "int" and not isinstance(value, numbers.Integral):
            return False
        if not math.isfinite(value):
            return False
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            return False
        return self.high is None or (value < self.high or (not self.high_open and value == self.high))


def integer(low=None, high=None, flag: str = "", **kw) -> Rule:
    return Rule("int", low, high, flag=flag, **kw)


def number(low=None, high=None, flag: str = "", **kw) -> Rule:
    return Rule("number", low, high, flag=flag, **kw)


def _rl(prefix: str, steps_flag: str) -> dict[str, Rule]:
    return {f"{prefix}.steps": integer(1, flag=steps_flag), f"{prefix}.n_envs": integer(1, optional=True),
            f"{prefix}.chunk_steps": integer(0)}


# PipelineConfig fields (dotted paths into its nested configs) and CLI-only settings.
RULES: dict[str, Rule] = {
    "seeds": integer(0, SEED_MAX, "--seeds", each=True),
    "expert_seed": integer(0, SEED_MAX),
    "n_val": integer(2), "n_test": integer(2),
    "epsilons": number(0, 1, each=True),
    "eval_episodes": integer(1, flag="--eval-episodes"),
    "kl_penalty": number(0, flag="--kl-penalty"),
    "iterations": integer(0),
    **_rl("rl", "--rl-steps"), **_rl("expert", "--expert-steps"),
    "reward.hidden": integer(1, flag="--hidden", each=True),
    "reward.lr": number(0, low_open=True, flag="--lr"),
    "reward.weight_decay": number(0, flag="--weight-decay"),
    "reward.batch_pairs": integer(1, flag="--batch-pairs"),
    "reward.max_epochs": integer(1, flag="--max-epochs"),
    "reward.patience": integer(1, flag="--patience"),
    "reward.normalize": Rule("bool", flag="--no-normalize"),
    "online.rollouts": integer(1), "online.reward_epochs": integer(1),
    "online.rl_fraction": number(0, low_open=True),
    # settings of the commands, not of a config
    "seed": integer(0, SEED_MAX, "--seed"),
    "workers": integer(0, flag="--workers", optional=True),
    "cpus_per_cell": number(0, low_open=True, flag="--cpus-per-cell"),
    "val_frac": number(0, 1, low_open=True, high_open=True, flag="--val-frac"),
}


def check_value(path: str, value: Any) -> None:
    """One line naming the setting, its flag, its range and the value when ``value`` breaks its rule."""
    rule = RULES[path]
    if rule.optional and value is None:
        return
    by = f" (set by {rule.flag})" if rule.flag else ""
    if rule.each:
        check(isinstance(value, (list, tuple)), f"{path} must be a list; got {value!r}{by}")
        bad = [v for v in value if not rule.ok(v)]
        if bad:
            raise MisrewardError(f"{path}: each value must be {rule.describe()}; got {bad[0]!r}{by}")
    elif not rule.ok(value):
        raise MisrewardError(f"{path} must be {rule.describe()}; got {value!r}{by}")


def check_fields(obj: Any, prefix: str = "") -> None:
    """Check every field of ``obj`` that has a rule under ``prefix`` (e.g. a RewardConfig under ``reward.``)."""
    for path in RULES:
        head, _, attr = path.rpartition(".")
        if head == prefix.rstrip(".") and hasattr(obj, attr):
            check_value(path, getattr(obj, attr))


def check_config(cfg) -> None:
    """Every ranged field of a PipelineConfig, its RL, reward and online configs."""
    check_fields(cfg)
    for part in ("rl", "expert", "reward", "online"):
        check_fields(getattr(cfg, part), part)
    for part in ("rl", "expert"):
        kwargs = getattr(cfg, part).kwargs
        check(isinstance(kwargs, dict), f"{part}.kwargs must be an object of SB3 constructor arguments; got {kwargs!r}")
