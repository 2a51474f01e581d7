"""The code's shape, checked: no line over 120 characters, no test importing another test module."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted(p for d in ("softgpt_cli", "tests", "benchmarks") for p in (ROOT / d).rglob("*.py"))


def test_no_line_over_120_characters():
    long = [f"{p.relative_to(ROOT)}:{i}" for p in SOURCES
            for i, line in enumerate(p.read_text().splitlines(), 1) if len(line) > 120]
    assert not long, long


def test_tests_import_only_helpers_not_other_tests_or_benchmarks():
    bad = []
    for p in sorted(set((ROOT / "tests").glob("*.py")) - {Path(__file__).resolve()}):
        for line in p.read_text().splitlines():
            if re.match(r"\s*(from|import) (tests\.test_\w+|benchmarks\b)", line) or "sys.path.insert" in line \
                    and "benchmarks" in line:
                bad.append(f"{p.name}: {line.strip()}")
    assert not bad, bad


def test_the_front_page_and_package_readmes_stay_short():
    """A newcomer reads README.md in two minutes; measurements live in docs/figures.md (issue #25)."""
    pages = [ROOT / "README.md", *sorted((ROOT / "softgpt_cli").glob("*/README.md"))]
    long = {str(p.relative_to(ROOT)): len(p.read_text()) for p in pages if len(p.read_text()) > 8000}
    assert not long, long
    links = re.findall(r"\]\(([^)#]+)\)", (ROOT / "README.md").read_text())
    missing = [link for link in links if "://" not in link and not (ROOT / link).exists()]
    assert not missing, missing


def test_the_readme_states_the_paper_table_the_committed_report_has():
    """The README's "paper against here" table is the study report's, as built from the committed parts
    (issue #28 item 6; since issue #45 the third study's, on goals no program made): rebuild the report
    and copy it with `bash scripts/paper-table.sh`."""
    report = (ROOT / "docs/results/cpu-study-3/report.md").read_text()
    start = report.index("| the paper | measured here | holds? |")
    table = report[start:report.index("\n\n", start)]
    assert table in (ROOT / "README.md").read_text()
