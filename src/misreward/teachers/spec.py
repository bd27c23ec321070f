"""Teacher specs: ``name[:key=value[,key=value]]`` stages joined by ``+``.

Examples: ``oracle``, ``stochastic:beta=1``, ``myopic:gamma=0.99+stochastic:beta=1+mistakes:eps=0.1``,
``skip:quantile=0.25``, ``equal:margin=0.5``. Values are numbers (``inf`` allowed where it makes
sense). Parsing validates every name, parameter and range up front, so a bad spec fails before
any labelling with one line that names the problem and the fix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from misreward.errors import MisrewardError, check

EXAMPLE = "myopic:gamma=0.99+stochastic:beta=1+mistakes:eps=0.1"

# name -> {parameter: default}; None marks a parameter without a default.
PARAMETERS: dict[str, dict[str, float | None]] = {
    "oracle": {},
    "stochastic": {"beta": 1.0},
    "myopic": {"gamma": 0.99},
    "skip": {"thresh": None, "quantile": None},
    "mistakes": {"eps": 0.1},
    "equal": {"margin": None},
}
DECIDERS = ("oracle", "stochastic")  # stages that turn returns into labels; at most one per spec


@dataclass(frozen=True)
class Stage:
    name: str
    params: dict[str, float] = field(default_factory=dict)

    def __str__(self) -> str:
        if not self.params:
            return self.name
        return self.name + ":" + ",".join(f"{k}={v:g}" for k, v in self.params.items())


def _number(text: str, name: str, key: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise MisrewardError(f"teacher {name!r}: {key} must be a number; got {text!r} (e.g. {name}:{key}=0.5)") from None
    check(not math.isnan(value), f"teacher {name!r}: {key} is NaN; give a number")
    return value


def _validate(name: str, p: dict[str, float]) -> None:
    if name == "stochastic":
        check(p["beta"] >= 0, f"teacher 'stochastic': beta must be >= 0 (0 is a coin flip, inf the oracle); got {p['beta']:g}")
    elif name == "myopic":
        check(0 < p["gamma"] <= 1, f"teacher 'myopic': gamma must lie in (0, 1] (1 is the oracle); got {p['gamma']:g}")
    elif name == "mistakes":
        check(0 <= p["eps"] <= 1, f"teacher 'mistakes': eps is a flip probability and must lie in [0, 1]; got {p['eps']:g}")
    elif name == "skip":
        given = [k for k in ("thresh", "quantile") if p.get(k) is not None]
        check(len(given) == 1, "teacher 'skip' needs exactly one of thresh= (an absolute return) or quantile= "
                               "(a quantile of the returns), e.g. skip:quantile=0.25")
        if "quantile" in given:
            check(0 <= p["quantile"] <= 1, f"teacher 'skip': quantile must lie in [0, 1]; got {p['quantile']:g}")
        else:
            check(math.isfinite(p["thresh"]), f"teacher 'skip': thresh must be finite; got {p['thresh']:g}")
    elif name == "equal":
        check(p.get("margin") is not None, "teacher 'equal' needs margin=, the return difference below which a pair "
                                           "is a tie, e.g. equal:margin=0.5")
        check(0 <= p["margin"] < math.inf, f"teacher 'equal': margin must be finite and >= 0; got {p['margin']:g}")


def parse(spec: str) -> list[Stage]:
    """Parse a teacher spec into its stages, in order; raise MisrewardError on anything wrong."""
    check(isinstance(spec, str) and spec.strip() != "", f"empty teacher spec; give e.g. 'oracle' or {EXAMPLE!r}")
    stages: list[Stage] = []
    for part in spec.split("+"):
        part = part.strip()
        check(part != "", f"teacher spec {spec!r} has an empty stage (a stray '+'); join stages like {EXAMPLE!r}")
        name, _, arg_text = part.partition(":")
        name = name.strip().lower()
        check(name in PARAMETERS, f"unknown teacher {name!r} in {spec!r}; known: {', '.join(PARAMETERS)} (e.g. {EXAMPLE!r})")
        known = PARAMETERS[name]
        params: dict[str, float | None] = dict(known)
        given: set[str] = set()
        for item in (a.strip() for a in arg_text.split(",")) if arg_text.strip() else ():
            key, eq, value = item.partition("=")
            key = key.strip().lower()
            check(eq == "=" and key != "" and value.strip() != "",
                  f"teacher {name!r}: parameter {item!r} must look like key=value, e.g. {name}:{next(iter(known), 'key')}=1")
            check(key in known, f"teacher {name!r} has no parameter {key!r}; "
                                + (f"its parameters: {', '.join(known)}" if known else "it takes none"))
            check(key not in given, f"teacher {name!r}: parameter {key!r} given twice; give it once")
            given.add(key)
            params[key] = _number(value.strip(), name, key)
        _validate(name, params)
        check(all(s.name != name for s in stages), f"teacher {name!r} appears twice in {spec!r}; give each stage once")
        stages.append(Stage(name, {k: v for k, v in params.items() if v is not None}))
    deciders = [s.name for s in stages if s.name in DECIDERS]
    check(len(deciders) <= 1, f"{' and '.join(deciders)} both decide the labels in {spec!r}; use one of them")
    return stages


def canonical(spec: str) -> str:
    """The spec with names lower-cased and every parameter (defaults included) written out."""
    return "+".join(str(s) for s in parse(spec))
