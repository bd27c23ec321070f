"""What the commands print: results as indented JSON, written as ``artifacts.to_jsonable`` writes
them to disk (dataclasses by their record, arrays as lists)."""

from __future__ import annotations

import json

from misreward.artifacts import to_jsonable


def print_json(data) -> None:
    print(json.dumps(to_jsonable(data), indent=2))
