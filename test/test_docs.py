"""The documents: the README is the manual (short, undated, its results table the one `mav-explore results`
prints), every relative link of README.md and docs/ leads to a file, and the committed tree outside the shipped
models stays small."""
from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path
from urllib.parse import unquote

import pytest

from mav_explore_cli import results

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
RESULTS = ROOT / "docs" / "results"
MAX_README_LINES = 400
MAX_TREE_BYTES = 10 * 1000 * 1000  # outside mav_explore_rl/models
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _between(text: str, begin: str, end: str) -> str:
    assert begin in text and end in text, f"markers {begin!r} and {end!r} not found"
    return text.split(begin, 1)[1].split(end, 1)[0].strip("\n") + "\n"


def _markdown_files() -> list[Path]:
    return [README] + sorted((ROOT / "docs").rglob("*.md"))


def test_readme_is_at_most_400_lines():
    lines = README.read_text().count("\n")
    assert lines <= MAX_README_LINES, f"README.md has {lines} lines, at most {MAX_README_LINES}"


def test_readme_has_no_dates_and_no_issue_numbers():
    text = README.read_text()
    dates = re.findall(r"\b\d{4}-\d{2}-\d{2}\b", text)
    issues = re.findall(r"\bissues? #?\d+", text, flags=re.IGNORECASE)
    assert not dates, f"dates in README.md: {dates}"
    assert not issues, f"issue references in README.md: {issues}"


def test_readme_results_table_is_what_the_results_command_prints():
    table = _between(README.read_text(), "<!-- results: begin -->", "<!-- results: end -->")
    assert table == results.readme_table(RESULTS), "README.md's results differ from `mav-explore results`: paste its output"


def test_results_page_is_what_the_results_command_prints():
    page = (ROOT / "docs" / "results" / "results.md").read_text()
    tables = _between(page, "<!-- results --full: begin -->", "<!-- results --full: end -->")
    assert tables == results.full_tables(RESULTS), ("docs/results/results.md differs from `mav-explore results --full`: "
                                             "paste its output")


def test_results_command_fails_on_a_folder_without_summaries(tmp_path, capsys):
    class Args:
        full = False
        folder = tmp_path
        kinds = None
    assert results.run(Args()) == 2
    assert "does not hold the results' summaries" in capsys.readouterr().out


def test_results_kinds_refuses_evaluations_of_other_episodes(tmp_path, capsys):
    heldout = ROOT / "docs" / "eval" / "heldout"
    fewer = json.loads((heldout / "dqn_frontier.json").read_text())
    fewer["episodes"] = fewer["episodes"][:-1]
    (tmp_path / "fewer.json").write_text(json.dumps(fewer))

    class Args:
        kinds = [heldout / "frontier_none.json", tmp_path / "fewer.json"]
    assert results.run(Args()) == 2
    assert "fewer was not flown on the baseline's episodes" in capsys.readouterr().out


def test_results_interval_is_seeded_and_brackets_the_mean():
    values = [0.1, 0.5, 0.9, 0.4, 0.7]
    mean, low, high = results.interval(values)
    assert results.interval(values) == (mean, low, high)
    assert low <= mean <= high


@pytest.mark.parametrize("page", _markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_leads_to_a_file(page):
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.DOTALL)  # code blocks hold no links
    broken = []
    for target in LINK.findall(text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # a URL or an anchor in the page
        path = unquote(target.split("#", 1)[0])
        if not (page.parent / path).exists():
            broken.append(target)
    assert not broken, f"{page.relative_to(ROOT)}: links to nothing: {broken}"


def test_tree_outside_the_models_is_at_most_10_mb():
    listed = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    sizes = {}
    for name in filter(None, listed.decode().split("\0")):
        path = ROOT / name
        if name.startswith("mav_explore_rl/models/") or not path.is_file():
            continue  # the shipped models; a file deleted but not yet committed
        sizes[name] = path.stat().st_size
    total = sum(sizes.values())
    largest = sorted(sizes.items(), key=lambda item: -item[1])[:5]
    assert total <= MAX_TREE_BYTES, f"{total / 1e6:.1f} MB committed outside the models; largest: {largest}"


def test_the_held_out_table_is_what_the_results_command_prints_from_the_committed_evaluations():
    page = (ROOT / "docs" / "experiments" / "mission-handover.md").read_text()
    table = _between(page, "<!-- kinds: begin -->", "<!-- kinds: end -->")
    command = next(line for line in page.splitlines() if line.startswith("mav-explore results --kinds"))
    continued = page[page.index(command):].split("\n")
    words = " ".join(line.rstrip("\\ ") for line in continued[:3]).split()[3:]
    paths = [ROOT / word.replace("$H", "docs/eval/heldout") for word in words]
    assert table == results.kinds_table(paths), "mission-handover.md's table differs: paste the command's output"
