"""What the benchmark scripts share: writing their JSON report."""

from __future__ import annotations

import json
from pathlib import Path


def write_report(report: dict, json_arg: str | None, default: Path, quick: bool, indent: int = 1) -> None:
    """``report`` as JSON at ``json_arg`` (or ``default``), printing where; a ``--quick`` run writes
    only to a path it was given (a smoke run never overwrites the recorded results)."""
    if quick and not json_arg:
        return
    out = Path(json_arg or default)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=indent))
    print(f"wrote {out}")
