"""``misreward tasks`` and ``misreward tasks show NAME``."""

from __future__ import annotations

from misreward import tasks


def _list(args) -> None:
    for name in tasks.names():
        spec = tasks.get(name)
        sets = ", ".join(f"{k} ({len(spec.resolve(k))})" for k in spec.feature_sets())
        print(f"{name:10s} {spec.env_id:26s} horizon {spec.horizon:4d}  features: {sets}")


def _show(args) -> None:
    spec = tasks.get(args.name)
    print(f"{spec.name}: {spec.description}")
    print(f"env: gymnasium.make({spec.env_id!r}), horizon {spec.horizon}")
    for col, tag in zip(spec.columns, spec.column_tags):
        print(f"  {col:32s} {tag}")
    for k, v in spec.feature_sets().items():
        print(f"set {k}: {' + '.join(v)}")
    for preset, rl in spec.rl_presets.items():
        print(f"RL, preset {preset}: {rl['algo']} {rl['steps']:,} steps" + (f" {rl['kwargs']}" if rl.get("kwargs") else ""))


def add_commands(sub) -> None:
    p = sub.add_parser("tasks", help="list tasks, or show one task's features")
    p.set_defaults(func=_list)
    tsub = p.add_subparsers(dest="tasks_command")
    show = tsub.add_parser("show", help="a task's named features, tags and feature sets")
    show.add_argument("name", help="a task name (misreward tasks) or 'package.module:SPEC'")
    show.set_defaults(func=_show)
