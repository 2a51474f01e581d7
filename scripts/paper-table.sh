#!/usr/bin/env bash
# Rebuild the study report from the committed parts and copy its "paper against here" table into
# README.md (issue #28 item 6; tests/test_style.py checks that the two agree).
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/softgpt run recipes/cpu-study.toml --report --quiet
.venv/bin/python - <<'PY'
from pathlib import Path
head = "| the paper | measured here | holds? |"
report, readme = Path("docs/results/cpu-study/report.md").read_text(), Path("README.md").read_text()
new = report[report.index(head):report.index("\n\n", report.index(head))]
old = readme[readme.index(head):readme.index("\n\n", readme.index(head))]
Path("README.md").write_text(readme.replace(old, new))
PY
