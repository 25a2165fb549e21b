"""Every number the README quotes comes from a committed JSON: the tables are made again from
those files (tools/published.py) and must appear in README.md as they are; each source records
its command, commit, CPU and date."""

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))

import published  # noqa: E402


def test_the_readme_tables_are_their_sources():
    readme = (ROOT / "README.md").read_text()
    assert published.results_table() in readme
    assert published.timings_table() in readme
    assert readme.index(published.results_table()) < len("\n".join(readme.splitlines()[:120]))


def test_every_source_names_its_command_commit_machine_and_date():
    folder = ROOT / published.RELEASE
    sources = sorted(folder.glob("*/metrics.json")) + sorted(folder.glob("*/robustness.json"))
    assert len(sources) == 6
    for path in sources:
        made = json.loads(path.read_text())["provenance"]
        assert {"command", "commit", "cpu", "date"} <= set(made), path
        assert made["commit"] != "unknown" and made["command"].startswith("marxbot-mj "), path
    timings = json.loads((folder / "timings.json").read_text())
    assert {"cpu", "date", "commit"} <= set(timings)
    assert all(row["command"] for row in timings["rows"])


def test_the_report_seed_was_the_one_written_down():
    seeds = (ROOT / "docs" / "results" / "SEEDS.md").read_text()
    for path in (ROOT / published.RELEASE).glob("*/metrics.json"):
        seed = json.loads(path.read_text())["config"]["seed"]
        assert f"| {seed} | 2026-12-25, before the runs |" in seeds, path


def _documented_commands() -> list[tuple[str, str]]:
    """Every `marxbot-mj ...` line of a fenced shell block in README.md, docs/ and the cards."""
    import re

    found = []
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    pages += sorted((ROOT / "models").glob("*/README.md"))
    for page in pages:
        for block in re.findall(r"```(?:bash|sh)?\n(.*?)```", page.read_text(), re.S):
            for line in block.replace("\\\n", " ").splitlines():
                line = line.split(" #")[0].strip()
                if line.startswith("marxbot-mj ") and "|" not in line and "…" not in line:
                    found.append((page.relative_to(ROOT).as_posix(), line))
    return found


def test_every_documented_command_parses_as_written():
    import shlex

    from marxbot_cli.main import build_parser

    commands = _documented_commands()
    assert len(commands) > 10
    refused = []
    for page, line in commands:
        argv = shlex.split(line)[1:]
        try:
            build_parser(argv).parse_args(argv)
        except SystemExit as exit_:
            if exit_.code:
                refused.append(f"{page}: {line}")
    assert not refused, refused


def test_the_benchmark_targets_table_is_its_sources():
    text = (ROOT / "docs" / "BENCHMARKS.md").read_text()
    assert published.benchmarks_table() in text
    for name in ("physics", "generate", "expert_rates"):
        record = json.loads((ROOT / "docs" / "benchmarks" / f"{name}.json").read_text())
        made = record.get("provenance", record)
        assert {"command", "commit", "cpu", "date"} <= set(made), name
