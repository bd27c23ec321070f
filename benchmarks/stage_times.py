"""Measurement: where a results root's time went, per kind of stage: how many stages of each kind
(policies on the true reward and on a learned one apart, per task), their core-minutes, the
longest one, the span from the first finished stage to the last, and the critical path: from the
last stage to finish back through the input that finished last, each stage's own wall time and
the wait before it started, which together make the run's wall time.

    python benchmarks/stage_times.py ROOT

A stage's time is its training's own record where it has one (``metrics.json``'s ``seconds``: RL
and reward training; a population's wall time split evenly over its members, since one core
trained them all), else its build's wall time in its manifest (``MANIFEST.json``'s ``built``;
stages built before manifests recorded it count as unknown). Run it after `misreward run --paper`
on an empty cache to see which stages a time target has to shrink.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections import defaultdict
from datetime import datetime
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine  # noqa: E402
from misreward.stage_bundles import stage_seconds  # noqa: E402


def _json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def stage_time(d: Path) -> tuple[float | None, str | None]:
    """A finished stage's core-seconds (None: not recorded) and when it finished (None: not recorded)."""
    return stage_seconds(d), _json(d / "MANIFEST.json").get("built", {}).get("finished")


def wall_span(d: Path) -> tuple[datetime, datetime] | None:
    """When a finished stage's build started and ended (wall clock), or None where not recorded.
    A policy's training record (``metrics.json``'s ``seconds``: its population's wall time) is its
    duration where it has one; else its build's wall seconds in the manifest."""
    built = _json(d / "MANIFEST.json").get("built", {})
    if not built.get("finished"):
        return None
    end = datetime.strptime(built["finished"], "%Y-%m-%dT%H:%M:%S%z")
    metrics = _json(d / "metrics.json")
    seconds = metrics["seconds"] if isinstance(metrics.get("seconds"), (int, float)) else built.get("seconds")
    if seconds is None:
        return None
    return datetime.fromtimestamp(end.timestamp() - seconds, end.tzinfo), end


def inputs(d: Path, by_hash: dict[str, Path]) -> list[Path]:
    """The stages a stage's config names (every 12-hex string in it that is a stage here)."""
    text = json.dumps(_json(d / "config.json").get("config", {}))
    return [by_hash[h] for h in sorted(set(re.findall(r"\b[0-9a-f]{12}\b", text))) if h in by_hash and by_hash[h] != d]


def critical_path(stages: list[Path]) -> list[tuple[Path, datetime, datetime]]:
    """From the stage that finished last, back through the input of each that finished last."""
    spans = {d: span for d in stages if (span := wall_span(d))}
    by_hash = {d.name: d for d in spans}
    if not spans:
        return []
    path, d = [], max(spans, key=lambda x: spans[x][1])
    while d is not None:
        path.append((d, *spans[d]))
        before = [i for i in inputs(d, by_hash) if i in spans]
        d = max(before, key=lambda x: spans[x][1]) if before else None
    return path[::-1]


def label(d: Path) -> str:
    record = _json(d / "config.json")
    kind, config = record.get("stage", d.parent.name), record.get("config", {})
    if kind == "policies":
        rl = config.get("rl", {})
        reward = "learned reward" if config.get("reward") else "true reward"
        return f"policies, {config.get('task', '?')} {rl.get('algo', '?')} {rl.get('backend', 'sb3')}, {reward}"
    return kind


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("root", type=Path, help="a results root (its stages/ folder is read)")
    args = ap.parse_args()
    stages = sorted(p.parent for p in (args.root / "stages").glob("*/*/DONE"))
    if not stages:
        sys.exit(f"stage_times: no finished stages under {args.root / 'stages'}; give a results root")
    groups: dict[str, list[float | None]] = defaultdict(list)
    finished = []
    for d in stages:
        seconds, at = stage_time(d)
        groups[label(d)].append(seconds)
        if at:
            finished.append(datetime.strptime(at, "%Y-%m-%dT%H:%M:%S%z"))
    print(f"machine (now): {machine()}")
    total = sum(s for times in groups.values() for s in times if s is not None)
    print(f"{len(stages)} stages, {total / 60:.1f} core-min recorded")
    for name, times in sorted(groups.items(), key=lambda kv: -sum(s or 0 for s in kv[1])):
        known = [s for s in times if s is not None]
        if not known:
            print(f"  {name:55s} {len(times):4d} stages, time not recorded (built before manifests kept it)")
            continue
        unknown = f", {len(times) - len(known)} unrecorded" if len(known) < len(times) else ""
        print(f"  {name:55s} {len(times):4d} stages {sum(known) / 60:8.1f} core-min "
              f"({100 * sum(known) / total if total else 0:4.1f} %), longest {max(known) / 60:.1f}{unknown}")
    if len(finished) > 1:
        print(f"first to last finished stage: {(max(finished) - min(finished)).total_seconds() / 60:.1f} min of wall time")
    if path := critical_path(stages):
        print("critical path (each stage's own wall time, and the wait after its input finished):")
        previous = None
        for d, start, end in path:
            wait = f", after {(start - previous).total_seconds() / 60:5.1f} min waiting" if previous else ""
            print(f"  {d.parent.name}/{d.name} {label(d):45s} {start:%H:%M:%S}-{end:%H:%M:%S} "
                  f"{(end - start).total_seconds() / 60:6.1f} min{wait}")
            previous = end
        print(f"  span of the path: {(path[-1][2] - path[0][1]).total_seconds() / 60:.1f} min")


if __name__ == "__main__":
    main()
