# ruff: noqa: E501  (the page's own lines, quoted whole)
"""docs/BENCHMARKS.md quotes its JSON: every figure on the page is rendered here from the file
under docs/ that recorded it and must appear as it is; every JSON the page names exists and
records its command, commit, CPU and date; and no figure stands on the page without a source.

A check is (source, text): ⟨path|format⟩ in the text stands for the JSON's value at path (keys
joined by '/'), written with format (Python's format spec; a leading '%' multiplies by 100
first; 'sp' is an integer with a space between thousands; 'M' and 'G' divide by 1e6 and 1e9).
A figure may wrap across lines on the page.

After a JSON is recorded again, `python tests/test_benchmarks_doc.py` prints every quoted text
rendered from today's files, and `python tools/published.py` the targets table and its list.
"""

import json
import re
import sys
from pathlib import Path

import docquote
import pytest
from docquote import one_line

ROOT = Path(__file__).resolve().parent.parent
PAGE = ROOT / "docs" / "BENCHMARKS.md"
sys.path.insert(0, str(ROOT / "tools"))

import published  # noqa: E402

PH = "docs/benchmarks/physics.json"
GE = "docs/benchmarks/generate.json"
ER = "docs/benchmarks/expert_rates.json"
SU = "docs/benchmarks/substeps.json"
WA = "docs/benchmarks/generate_warp_cpu.json"
TR = "docs/training/bench_train.json"
VE = "docs/gym/vector.json"
VC = "docs/reliability/verify_cost.json"
ON = "docs/onnx/latency.json"
EP = "docs/expert/physics.json"
TI = f"{published.RELEASE}/timings.json"

CHECKS = [
    (PH, 'Recorded by `⟨provenance/command|⟩` at commit ⟨provenance/commit|⟩ on ⟨provenance/cpu|⟩, ⟨provenance/date|⟩ ([`benchmarks/physics.json`](benchmarks/physics.json)):'),
    (PH, '| bare `mj_step` (dt ⟨timestep_s|g⟩ s), one thread | ⟨mj_step_per_s|sp⟩ steps/s = ⟨bare_control_steps_per_s|sp⟩ control steps/s |'),
    (PH, '| the same with the 180 MJCF rangefinders every substep | ⟨mj_step_with_rangefinders_per_s|sp⟩ steps/s |'),
    (PH, '| one 180-ray colour scan (`Physics.scan`) | ⟨scans_per_s|sp⟩ scans/s |'),
    (PH, '| control steps through the dm_env API | ⟨dm_env_control_steps_per_s|sp⟩ /s: ⟨dm_env_ratio_to_bare|.2f⟩ of bare (rounds ⟨dm_env_ratios/0|.3f⟩, ⟨dm_env_ratios/1|.3f⟩, ⟨dm_env_ratios/2|.3f⟩, ⟨dm_env_ratios/3|.3f⟩, ⟨dm_env_ratios/4|.3f⟩) |'),
    (PH, "| the same, asking the expert's label every step | ⟨dm_env_control_steps_with_expert_per_s|sp⟩ /s: ⟨dm_env_with_expert_ratio_to_bare|.2f⟩ of bare |"),
    (GE, 'Recorded by `⟨provenance/command|⟩` at commit ⟨provenance/commit|⟩ on ⟨provenance/cpu|⟩, ⟨provenance/date|⟩ ([`benchmarks/generate.json`](benchmarks/generate.json)):'),
    (GE, "| runs, expert, threads | ⟨runs|d⟩, '⟨expert|⟩', ⟨threads|d⟩ |"),
    (GE, '| samples written; runs that reached the goal | ⟨samples|sp⟩; ⟨reached_fraction|%.1f⟩ % |'),
    (GE, '| generation, median round | ⟨control_steps_per_s|sp⟩ control steps/s (⟨sim_seconds_per_wall_second|.0f⟩ simulated s per wall s) |'),
    (GE, '| bare batched replay of the same runs, same round | ⟨bare_physics_control_steps_per_s|sp⟩ control steps/s |'),
    (GE, '| ratio to bare physics, rounds | ⟨ratios/0|.3f⟩, ⟨ratios/1|.3f⟩, ⟨ratios/2|.3f⟩: median **⟨ratio_to_bare_physics|.2f⟩** |'),
    (GE, '| the whole command (median round) | ⟨wall_seconds|.1f⟩ s, ⟨setup_seconds|.2f⟩ s of it setup |'),
    (EP, 'Recorded ([`expert/physics.json`](expert/physics.json)) at commit ⟨provenance/commit|⟩ on ⟨provenance/cpu|⟩, ⟨provenance/date|⟩ (load average ⟨load_average_1min_at_end|.1f⟩ at its end), each row by its own command (`marxbot-mj generate ... --threads 1`, in the JSON):'),
    (EP, "| 'smooth' (the default) | Task 1, mono | ⟨entries/t1-smooth-mono-s0/summary/control_steps_per_s|sp⟩ | ⟨entries/t1-smooth-mono-s0/summary/wall_seconds|.1f⟩ s |"),
    (EP, "| 'clearance' (the default before 'smooth') | Task 1, mono | ⟨entries/t1-clearance-mono-s0/summary/control_steps_per_s|sp⟩ | ⟨entries/t1-clearance-mono-s0/summary/wall_seconds|.1f⟩ s |"),
    (EP, "| 'paper' (the paper's law) | Task 1, mono | ⟨entries/t1-paper-mono-s0/summary/control_steps_per_s|sp⟩ | ⟨entries/t1-paper-mono-s0/summary/wall_seconds|.1f⟩ s |"),
    (EP, "| 'smooth' | Task 2 (ring goals), poly | ⟨entries/t2-smooth-poly-s0/summary/control_steps_per_s|sp⟩ | ⟨entries/t2-smooth-poly-s0/summary/wall_seconds|.1f⟩ s |"),
    (EP, "| 'paper' | Task 2 (ring goals), poly | ⟨entries/t2-paper-poly-s0/summary/control_steps_per_s|sp⟩ | ⟨entries/t2-paper-poly-s0/summary/wall_seconds|.1f⟩ s |"),
    (ER, 'Recorded by `⟨command|⟩` at commit ⟨commit|⟩ on ⟨cpu|⟩, ⟨date|⟩ ([`benchmarks/expert_rates.json`](benchmarks/expert_rates.json)), ⟨runs|d⟩ runs a round:'),
    (ER, '| 1 | ⟨control_steps_per_s/smooth/0|sp⟩ | ⟨control_steps_per_s/replanning/0|sp⟩ | ⟨replanning_over_smooth/0|.2f⟩ |'),
    (ER, '| 2 | ⟨control_steps_per_s/smooth/1|sp⟩ | ⟨control_steps_per_s/replanning/1|sp⟩ | ⟨replanning_over_smooth/1|.2f⟩ |'),
    (ER, '| 3 | ⟨control_steps_per_s/smooth/2|sp⟩ | ⟨control_steps_per_s/replanning/2|sp⟩ | ⟨replanning_over_smooth/2|.2f⟩ |'),
    (ER, '| median | | | **⟨median_ratio|.2f⟩** |'),
    (SU, 'Recorded by `⟨provenance/command|⟩` at commit ⟨provenance/commit|⟩ on ⟨provenance/cpu|⟩, ⟨provenance/date|⟩:'),
    (SU, '| 10 | ⟨speed/10/generate_vs_10|.2f⟩× | ⟨speed/10/bare_vs_10|.2f⟩× | ⟨speed/10/generate_vs_bare|.2f⟩ | ⟨motion/10/summary/checks_passed|d⟩ of ⟨motion/10/summary/checks|d⟩ |'),
    (SU, '| 5 | ⟨speed/5/generate_vs_10|.2f⟩× | ⟨speed/5/bare_vs_10|.2f⟩× | ⟨speed/5/generate_vs_bare|.2f⟩ | ⟨motion/5/summary/checks_passed|d⟩ of ⟨motion/5/summary/checks|d⟩ |'),
    (SU, '| 2 | ⟨speed/2/generate_vs_10|.2f⟩× | ⟨speed/2/bare_vs_10|.2f⟩× | ⟨speed/2/generate_vs_bare|.2f⟩ | ⟨motion/2/summary/checks_passed|d⟩ of ⟨motion/2/summary/checks|d⟩ |'),
    (WA, "Recorded by `⟨provenance/command|⟩` at commit ⟨provenance/commit|⟩ on ⟨provenance/cpu|⟩, ⟨provenance/date|⟩ ([`benchmarks/generate_warp_cpu.json`](benchmarks/generate_warp_cpu.json); mujoco-warp ⟨simulation/mujoco-warp|⟩, warp-lang ⟨simulation/warp-lang|⟩, device '⟨simulation/device|⟩'):"),
    (WA, "| runs, expert | ⟨runs|d⟩, '⟨expert|⟩'; ⟨reached_fraction|%.1f⟩ % reached the goal |"),
    (WA, "| generation on Warp's CPU device, median round | ⟨control_steps_per_s|.1f⟩ control steps/s |"),
    (WA, "| Warp's bare stepping of the same runs | ⟨bare_physics_control_steps_per_s|d⟩ control steps/s |"),
    (WA, '| ratio to its bare stepping, rounds | ⟨ratios/0|.3f⟩, ⟨ratios/1|.3f⟩, ⟨ratios/2|.3f⟩: median **⟨ratio_to_bare_physics|.2f⟩** |'),
    (WA, "| the MuJoCo backend on the same runs, same round | ⟨mujoco_backend_control_steps_per_s|sp⟩ control steps/s: Warp's CPU device at ⟨ratio_to_mujoco_backend|.3f⟩ of it |"),
    (WA, "| the whole command (median round) | ⟨wall_seconds|.1f⟩ s, ⟨setup_seconds|.1f⟩ s of it setup, Warp's kernels included |"),
    (TR, 'Recorded by `⟨provenance/command|⟩` at commit ⟨provenance/commit|⟩ on ⟨provenance/cpu|⟩, ⟨provenance/date|⟩, batch ⟨batch_size|d⟩, ⟨threads|d⟩ threads, torch ⟨torch|⟩ ([`training/bench_train.json`](training/bench_train.json)):'),
    (TR, '| baseline | ⟨baseline/flops_per_sample|M⟩ | ⟨baseline/samples_per_s|sp⟩ | ⟨baseline/median_samples_per_s|sp⟩ | **⟨baseline/flops_ratio|.2f⟩** |'),
    (TR, '| max pooling + dropout | ⟨maxpool+dropout/flops_per_sample|M⟩ | ⟨maxpool+dropout/samples_per_s|sp⟩ | ⟨maxpool+dropout/median_samples_per_s|sp⟩ | ⟨maxpool+dropout/flops_ratio|.2f⟩ |'),
    (TR, '| 2048³ matmul | | ⟨matmul_flops_per_s|G⟩ GFLOP/s best | ⟨median_matmul_flops_per_s|G⟩ GFLOP/s median | |'),
    (TR, 'This run shared both cores with other work (load average ⟨load_average_1min_at_end|.1f⟩ at its end):'),
    (VE, "| the Gymnasium vector env against the runner's `run()`, ⟨envs|d⟩ envs, ⟨threads|d⟩ thread (`⟨provenance/command|⟩`; ⟨provenance/cpu|⟩, ⟨provenance/date|⟩) | ⟨vector_control_steps_per_s|sp⟩ / ⟨runner_run_control_steps_per_s|sp⟩ control steps/s: **⟨ratio_to_runner|.2f⟩** | [`gym/vector.json`](gym/vector.json) | [`docs/GYM.md`](GYM.md) |"),
    (VC, "| verifying a ⟨runs|d⟩-run dataset's checksums on opening (`⟨command|⟩`; ⟨cpu|⟩, ⟨date|⟩) | ⟨verify_cost_s|.3f⟩ s, against ⟨read_every_step_s|.3f⟩ s to read every step array once | [`reliability/verify_cost.json`](reliability/verify_cost.json) | [`docs/RELIABILITY.md`](RELIABILITY.md) |"),
    (ON, '| one `task1-poly` decision at batch 1, one thread, p50 (`⟨command|⟩`; ⟨cpu|⟩, ⟨date|⟩) | torch ⟨models/task1-poly/torch/raw_batch1/p50_ms|.2f⟩ ms, onnxruntime ⟨models/task1-poly/onnxruntime/raw_batch1/p50_ms|.3f⟩ ms | [`onnx/latency.json`](onnx/latency.json) | [`docs/ONNX.md`](ONNX.md) |'),
    (TI, '| ⟨rows/2/what|⟩ (⟨cpu|⟩, ⟨date|⟩) | ⟨rows/2/seconds|.0f⟩ s | [`timings.json`](results/release-2026-12-25/timings.json) | [`docs/results/README.md`](results/README.md) |'),
]  # fmt: skip


# What may stand on the page with a digit and no JSON behind it: the targets (thresholds, not
# measurements), the settings a benchmark runs with, dates, issue numbers and names.
NOT_FIGURES = (
    "≥ 0.2", "≥ 0.8", "≥ 0.7", "≥ 0.35", "≥ 300 000", "≤ 2 s", "≤ 3 s",
    "≤ 5 min", "≤ 60 min", "under 60 s", "2000 runs", "2000 Task 1 or Task 2 runs",
    "2000-run", "2-core", "2 threads", "2 cores", "180-ray", "180 MJCF", "2048³", "batch of 256",
    "mujoco-warp", "AVX2", "AVX-512", "2D", "8-bit", "k3", "k + 2", "[0, 1]", "mj_step",
    "issue 33", "issue 3", "issue 4", "issue 10", "issue 13", "10 substeps", "at 10",
    "2026-12-25", "2026-12-23", "2026-12-12", "Task 1", "Task 2", "x86_64", "seed 0", "lz4",
    "vs 10", "float32", "L/2", "1 + β",
)  # fmt: skip


def render(text: str, source: str) -> str:
    return docquote.render(text, json.loads((ROOT / source).read_text()))


@pytest.mark.parametrize(("source", "text"), CHECKS)
def test_the_page_quotes_its_source(source, text):
    expected = one_line(render(text, source))
    assert expected in one_line(PAGE.read_text()), (
        f"docs/BENCHMARKS.md should say {expected!r} ({source})"
    )


def test_the_targets_table_and_its_list_are_their_sources():
    page = PAGE.read_text()
    table, summary = published.benchmarks_table(), published.benchmarks_summary()
    assert f"{table}\n\n{summary}\n" in page
    assert page.index(table) < page.index("\n## Physics")  # the first thing a reader finds


def _named_sources(page: str) -> set[str]:
    """The JSON files the page names, as paths from the repository's root: links are relative
    to docs/, paths in the text from the root; where a command writes under logs/, it is an
    example, not a source."""
    found = set()
    for name in re.findall(r"[\w./-]+/[\w.-]+\.json", page):
        if name.startswith("logs/"):
            continue
        for path in (ROOT / name, ROOT / "docs" / name):
            if path.is_file():
                found.add(path.relative_to(ROOT).as_posix())
                break
        else:
            raise AssertionError(f"docs/BENCHMARKS.md names {name}, which is not a file")
    return found


def _provenance(record: dict) -> dict:
    """command, commit, cpu and date, wherever the file keeps them (its top level, `provenance`,
    `machine`; one command per entry or row where the file holds several)."""
    made = {**record.get("machine", {}), **record, **record.get("provenance", {})}
    if "command" not in made or made["command"].startswith("each entry"):
        rows = record.get("rows") or list(record.get("entries", {}).values())
        commands = [row.get("command") for row in rows]
        made["command"] = commands if commands and all(commands) else None
    return made


def test_every_source_the_page_names_exists_and_records_what_made_it():
    page = PAGE.read_text()
    named = _named_sources(page)
    assert {source for source, _ in CHECKS} <= named  # every quoted source is named, linked
    for source in sorted(named):
        made = _provenance(json.loads((ROOT / source).read_text()))
        for key in ("command", "commit", "cpu", "date"):
            assert made.get(key) not in (None, "", "unknown"), (source, key)
        # the page's first paragraph says its figures are from the 2-core AMD EPYC VM
        assert made["cpu"].startswith("AMD EPYC"), f"{source} ran on {made['cpu']}: say so"


def _unsourced(page: str) -> str:
    """The page without what is sourced or is no figure: the targets table and its list, the
    quoted texts, commands, code, link targets and headings."""
    text = page.replace(published.benchmarks_table(), " ")
    text = text.replace(published.benchmarks_summary(), " ")
    text = re.sub(r"```.*?```", " ", text, flags=re.S)  # commands
    text = re.sub(r"^#.*$", " ", text, flags=re.M)  # headings
    text = one_line(text)
    quoted = sorted((one_line(render(t, s)) for s, t in CHECKS), key=len, reverse=True)
    for figure in quoted:
        text = text.replace(figure, " ")
    text = re.sub(r"`[^`]*`", " ", text)  # code: paths, commands, names
    text = re.sub(r"\]\([^)]*\)", "]", text)  # link targets
    for phrase in NOT_FIGURES:
        text = text.replace(phrase, " ")
    return text


def test_no_figure_stands_on_the_page_without_its_source():
    text = _unsourced(PAGE.read_text())
    left = [text[max(0, m.start() - 40) : m.end() + 40] for m in re.finditer(r"\d", text)]
    assert not left, f"figures on docs/BENCHMARKS.md without a source: {left}"


def test_no_prose_paragraph_is_longer_than_ten_lines():
    text = re.sub(r"```.*?```", "", PAGE.read_text(), flags=re.S)
    for block in text.split("\n\n"):
        lines = block.strip().splitlines()
        if lines and not lines[0].startswith(("|", "*", "#")):
            assert len(lines) <= 10, lines[0]


if __name__ == "__main__":  # the quoted texts, rendered from today's JSON
    for source, text in CHECKS:
        print(f"{source}:\n{render(text, source)}\n")
