#!/usr/bin/env bash
# Rebuild the third study's report (goals no program made, issue #45) from the committed parts and copy
# its "paper against here" table into README.md (tests/test_style.py checks that the two agree). The
# README's program-goal row is the second study's (docs/results/cpu-study-2/report.md, finished).
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/softgpt run recipes/cpu-study-3.toml --report --quiet
.venv/bin/python - <<'PY'
from pathlib import Path
head = "| the paper | measured here | holds? |"
report, readme = Path("docs/results/cpu-study-3/report.md").read_text(), Path("README.md").read_text()
new = report[report.index(head):report.index("\n\n", report.index(head))]
old = readme[readme.index(head):readme.index("\n\n", readme.index(head))]
Path("README.md").write_text(readme.replace(old, new))
PY
