"""Writing a benchmark's figures: the JSON file that bench.report gathers into REPORT.md."""

import json
from pathlib import Path


def write_figures(out: str, figures: dict) -> int:
    """Write figures as indented JSON to out (making its folder), say where; return 0."""
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(figures, indent=2))
    print(f'wrote {path}')
    return 0
