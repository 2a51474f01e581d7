"""One home for what the benchmarks do with their JSON lines: print one, append it to --out, read a file."""
from __future__ import annotations

import json
import os
import time
from pathlib import Path


def stamp() -> dict:
    """The load average and the date, for a line's absolute figures."""
    return {"load": round(os.getloadavg()[0], 2), "date": time.strftime("%Y-%m-%d")}


def emit(line: dict, out: Path | None) -> None:
    """Print ``line`` as JSON and append it to ``out`` (when given)."""
    text = json.dumps(line)
    print(text, flush=True)
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        with open(out, "a") as f:
            f.write(text + "\n")


def read_lines(path: Path) -> list[dict]:
    """The JSON lines of a file."""
    return [json.loads(x) for x in Path(path).read_text().splitlines() if x.strip()]
