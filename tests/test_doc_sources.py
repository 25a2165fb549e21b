# ruff: noqa: E501  (a table of the docs' own lines, quoted whole)
"""Every figure the docs quote comes from a committed JSON beside them: each check below renders
the doc's text from its source and fails where the doc says otherwise, so a figure cannot
drift from its source; each source records its command, commit, CPU and date.

A check is (doc, JSON, text): the text is what the doc must hold, with ⟨path|format⟩ standing
for the JSON's value at path (keys joined by '/'), written with format (Python's format spec;
a leading '%' multiplies by 100 first, a leading 'mm' writes metres in millimetres; 'sp' is an
integer with a space between thousands; 'MB' bytes in megabytes).
"""

import json
import re
from pathlib import Path

import pytest
from docquote import one_line, render

ROOT = Path(__file__).resolve().parent.parent
RELEASE = "docs/results/release-2026-12-25"

PHYSICS = "docs/expert/physics.json"
UNICYCLE = "docs/expert/unicycle.json"
QUOTED = "docs/paper/quoted.json"
TOOLS = "docs/expert/tools.json"

_PAPER_ROWS = (
    "1: baseline, MSE, monochrome",
    "1: max pooling + dropout, MSE, monochrome",
    "2: max pooling + dropout, Smooth L1, monochrome",
    "3: max pooling + dropout, MSE, polychrome",
)

_VARIANTS = (
    "**ours** (hysteresis 0.05 m)",
    "ours, 300 steps",
    "paper's every-step gear re-check (hysteresis 0)",
    "hysteresis 0, 300 steps",
    "original v order: min(v_max, k3 r) / (1 + β\\|κ\\|^λ)",
    "original turn rate 2ω (L instead of L/2)",
    "each wheel clipped on its own",
    "β = 0.4 taken in metres",
    "no reverse gear",
)
_BOXES = ("x, y ±5 cm, ±10°", "x ±2 cm, y ±5 mm, ±10°", "x ±2 cm, y ±1 mm, ±3°")
_STEPS = "⟨{0}/steps/p50|.0f⟩ / ⟨{0}/steps/p99|.0f⟩ / ⟨{0}/steps/max|d⟩"
_RUN = "⟨{0}/reached|%.2f⟩ %, ⟨{0}/contact|%.1f⟩ %, ⟨{0}/pinned|d⟩"


def _r(command: str, i: int = 0) -> str:
    return f"rows/{command.replace(' ', '_')}/{i}"


# docs/EXPERT.md's tables, each rendered whole from its source (tools/ rows: docs/expert/*.json)
EXPERT_TABLES = {
    "unicycle variants": (UNICYCLE, [
        "| variant | reached | misses | median steps | max steps | through station |",
        "|---|---|---|---|---|---|",
        *(f"| {label} | ⟨variants/{i}/reached|.2f⟩ % | ⟨variants/{i}/misses|.0f⟩ | "
          f"⟨variants/{i}/median|.0f⟩ | ⟨variants/{i}/max|.0f⟩ | ⟨variants/{i}/through|.1f⟩ % |"
          for i, label in enumerate(_VARIANTS)),
    ]),
    "hysteresis sweep": (UNICYCLE, [
        "| hysteresis (m) | " + " | ".join(f"⟨sweep/{i}/hysteresis|g⟩" for i in range(7)) + " |",
        "|---|---|---|---|---|---|---|---|",
        "| misses | " + " | ".join(f"⟨sweep/{i}/misses|.0f⟩" for i in range(7)) + " |",
        "| runs with > 4 gear switches | "
        + " | ".join(f"⟨sweep/{i}/switching|.0f⟩" for i in range(7)) + " |",
    ]),
    "physics, Task 1": (PHYSICS, [
        "| expert | station | reached within 200 steps | median steps | max steps | runs touching the station |",
        "|---|---|---|---|---|---|",
        *(f"| {label} | mono | ⟨entries/{key}/summary/reached_fraction|%.2f⟩ % | "
          f"⟨entries/{key}/summary/steps_to_goal/median|.0f⟩ | ⟨entries/{key}/summary/steps_to_goal/max|d⟩ | "
          f"⟨entries/{key}/summary/station_contact_fraction|%.2f⟩ % |"
          for label, key in (("paper's law (`--expert paper`: hysteresis only)", "t1-paper-mono-s0"),
                             ("ours (`--expert clearance`, the default before `smooth`)", "t1-clearance-mono-s0"),
                             ("**ours, `smooth` (the default)**", "t1-smooth-mono-s0"))),
    ]),
    "labels": (TOOLS, [
        "| box | expert | max \\|ω\\| | median \\|ω\\| | max ω jump | jumps | flips |",
        "|---|---|---|---|---|---|---|",
        *(f"| {box if expert == 'clearance' else ''} | {label} | ⟨labels/{i}/{expert}/max_abs_omega|.2f⟩ | "
          f"⟨labels/{i}/{expert}/median_abs_omega|.2f⟩ | ⟨labels/{i}/{expert}/max_jump|.2f⟩ | "
          f"⟨labels/{i}/{expert}/jumps_pct|.2f⟩ % | ⟨labels/{i}/{expert}/flips_pct|.2f⟩ % |"
          for i, box in enumerate(_BOXES)
          for expert, label in (("clearance", "clearance"), ("smooth", "smooth"),
                                ("smooth (entered)", "smooth, once within 5 cm"))),
    ]),
    "noisy stand-in": (TOOLS, [
        "| stand-in on | noise | reached | states within 2 cm | their labels with \\|ω\\| > 1 rad/s | median \\|ω\\| there |",
        "|---|---|---|---|---|---|",
        *(f"| {name} | {noise} | ⟨{_r(cmd, i)}/reached|%.1f⟩ % | ⟨{_r(cmd, i)}/near|%.0f⟩ % | "
          f"⟨{_r(cmd, i)}/near_above_1|%.1f⟩ % | ⟨{_r(cmd, i)}/near_median_abs_omega|.3f⟩ |"
          for cmd, noise in (("learner --runs 1000", "6 mm/s"),
                             ("learner --runs 1000 --bias 0.003", "6 mm/s + 3 mm/s bias"))
          for i, name in enumerate(("clearance", "smooth"))),
    ]),
    "variants in physics": (TOOLS, [
        "| expert / variant | reached, contact, pinned | median / p99 / max steps |",
        "|---|---|---|",
        *(f"| {label} | {_RUN.format(_r(cmd))} | {_STEPS.format(_r(cmd))} |"
          for label, cmd in (
              ("**smooth** (the default)", "physics --task fixed_goal --seed 0"),
              ("smooth without the near-goal law", "physics --task fixed_goal --variant no-near --seed 0"),
              ("smooth without the back-off (= `steady`)", "physics --task fixed_goal --variant no-backoff --seed 0"),
              ("smooth without the planner", "physics --task fixed_goal --variant no-planner --seed 0"),
              ("smooth without the corridor", "physics --task fixed_goal --variant no-corridor --seed 0"))),
    ]),
    "off-path starts": (TOOLS, [
        "| starts | expert | reached, contact, pinned | median / p99 / max steps |",
        "|---|---|---|---|",
        *(f"| {starts} | {label} | {_RUN.format(_r(cmd, i))} | {_STEPS.format(_r(cmd, i))} |"
          for starts, label, cmd, i in (
              ("within 10 cm of the goal, any heading", "clearance", "offpath --kind disc", 0),
              ("", "**smooth**", "offpath --kind disc", 1),
              ("just past the goal in the strip (x 0–0.39 m, \\|y\\| ≤ 8.5 cm; in the cavity the arms leave 1.5 cm), heading ±45°", "clearance", "offpath --kind strip", 0),
              ("", "smooth without the corridor", "offpath --kind strip --variant no-corridor", 0),
              ("", "**smooth**", "offpath --kind strip", 1))),
    ]),
    "ring goals": (TOOLS, [
        "| expert / variant | reached, contact, pinned | median / p99 / max steps |",
        "|---|---|---|",
        *(f"| {label} | {_RUN.format(_r(cmd))} | {_STEPS.format(_r(cmd))} |"
          for label, cmd in (
              ("smooth without the planner (Park–Kuipers + near-goal law)", "physics --task ring_goal --variant no-planner --seed 0"),
              ("smooth, forward gear only", "physics --task ring_goal --variant forward-only --seed 0"),
              ("**smooth** (the default)", "physics --task ring_goal --seed 0"))),
    ]),
}  # fmt: skip

CHECKS = [
    # docs/PAPER.md: the paper's values as its source gives them
    *(
        ("docs/PAPER.md", QUOTED,
         f"| {row} | ⟨r2_original/rows/{row}/linear|.3f⟩ | ⟨r2_original/rows/{row}/angular|.3f⟩ |")
        for row in _PAPER_ROWS
    ),
    ("docs/PAPER.md", QUOTED,
     "| ≈ ⟨closed_loop_read_off/monochrome/cm|g⟩ cm / ⟨closed_loop_read_off/monochrome/rad|g⟩ rad "
     "| `⟨closed_loop_read_off/monochrome/figure|⟩` |"),
    ("docs/PAPER.md", QUOTED,
     "| ≈ ⟨closed_loop_read_off/polychrome/cm|g⟩ cm / ⟨closed_loop_read_off/polychrome/rad|g⟩ rad "
     "| `⟨closed_loop_read_off/polychrome/figure|⟩` |"),
    ("docs/PAPER.md", QUOTED,
     "≈ ⟨task2_stuck/runs|d⟩ of ⟨task2_stuck/of|d⟩ (≈ ⟨task2_stuck/percent|d⟩ %)"),
    ("docs/PAPER.md", QUOTED, "about ⟨task1_expert_steps/min|d⟩–⟨task1_expert_steps/max|d⟩ steps"),
    # docs/GYM.md: the vector env's speed
    ("docs/GYM.md", "docs/gym/vector.json",
     "| ⟨vector_control_steps_per_s|sp⟩ / ⟨runner_run_control_steps_per_s|sp⟩ | "
     "⟨ratios/0|.3f⟩ / ⟨ratios/1|.3f⟩ / ⟨ratios/2|.3f⟩ | **⟨ratio_to_runner|.2f⟩** |"),
    ("docs/GYM.md", "docs/benchmarks/physics.json",
     "⟨dm_env_control_steps_per_s|sp⟩ control steps/s in one thread"),
    # docs/EXPORT.md: the exports' speed and size
    *(
        ("docs/EXPORT.md", "docs/export/speed.json",
         f"| {label} | ⟨entries/{key}/wall_s|.1f⟩ | ⟨entries/{key}/cpu_s|.1f⟩ | "
         f"⟨entries/{key}/bytes|MB⟩ |")
        for label, key in (
            ("LeRobot", "lerobot"),
            ("robomimic", "robomimic"),
            ("robomimic `--no-next-obs`", "robomimic-no-next-obs"),
        )
    ),
    # docs/results/README.md: the released controllers on their report seed
    *(
        ("docs/results/README.md", f"{RELEASE}/{name}/metrics.json",
         f"| [`{name}`](../../models/{name}) | ⟨learned/success_docking|%.1f⟩ % | "
         "⟨learned/success_strict|%.1f⟩ % | ⟨learned/final_position_error_m/median|mm.1f⟩ | "
         "⟨learned/final_position_error_m/p90|mm.1f⟩ | ⟨learned/station_contact_fraction|%.1f⟩ % | "
         "⟨expert/success_docking|%.2f⟩ % / ⟨expert/success_strict|%.2f⟩ % | "
         "⟨config/runs|d⟩ of seed ⟨config/seed|d⟩ | ⟨provenance/commit|⟩, ⟨provenance/date|⟩ |")
        for name in ("task1-poly", "task1-mono", "task2-poly")
    ),
    ("docs/results/README.md", f"{RELEASE}/task2-poly/metrics.json",
     "in ⟨expert/success_strict|%.1f⟩ % of the Task 2 runs"),
    *(
        ("docs/results/README.md", f"{RELEASE}/timings.json",
         f"| ⟨rows/{i}/what|⟩ | ⟨rows/{i}/seconds|.0f⟩ s |")
        for i in range(6)
    ),
    ("docs/results/README.md", PHYSICS,
     "reaches ⟨entries/t1-smooth-mono-s0/summary/reached_fraction|%.2f⟩ % of Task 1 goals and "
     "⟨entries/t2-smooth-poly-s0/summary/reached_fraction|%.2f⟩ % of Task 2 goals (the paper's law: "
     "⟨entries/t1-paper-mono-s0/summary/reached_fraction|%.2f⟩ % and "
     "⟨entries/t2-paper-poly-s0/summary/reached_fraction|%.2f⟩ %"),
    # docs/EXPERT.md: the figures in its prose (its tables: EXPERT_TABLES below)
    ("docs/EXPERT.md", UNICYCLE, "only ⟨variants/7/reached|.2f⟩ % of Task 1 runs arrive within 200 steps"),
    ("docs/EXPERT.md", PHYSICS,
     "The one remaining miss of 'clearance' (run ⟨entries/t1-clearance-mono-s0/summary/unreached_runs/0|d⟩ of seed 0)"),
    ("docs/EXPERT.md", PHYSICS,
     "⟨entries/t2-paper-poly-s0/summary/reached_fraction|%.1f⟩ % reach the goal, "
     "⟨entries/t2-paper-poly-s0/summary/station_contact_fraction|%.1f⟩ % touch the station, median "
     "⟨entries/t2-paper-poly-s0/summary/steps_to_goal/median|.0f⟩ steps"),
    ("docs/EXPERT.md", PHYSICS,
     "⟨entries/t1-steady-poly-s0/summary/reached_fraction|%.1f⟩ % of 2000 poly Task 1 runs of seed 0 "
     "reach the strict tolerance, ⟨entries/t1-steady-poly-s0/summary/station_contact_fraction|%.0f⟩ % contact"),
    ("docs/EXPERT.md", PHYSICS,
     "'smooth' reaches the strict tolerance in ⟨entries/t1-neargoal-smooth-s6/summary/reached_fraction|%.1f⟩ % "
     "of runs and 'steady' in ⟨entries/t1-neargoal-steady-s6/summary/reached_fraction|%.1f⟩ %"),
    ("docs/EXPERT.md", PHYSICS,
     "in only ⟨entries/t2-aligning-poly-s0/summary/reached_fraction|%.1f⟩ % of runs, with no contact "
     "(⟨entries/t2-aligning-poly-s0/summary/station_contact_fraction|%.0f⟩ %)"),
    ("docs/EXPERT.md", PHYSICS,
     "⟨entries/t2-smooth-poly-s0/summary/reached_fraction|%.0f⟩ % reached, median "
     "⟨entries/t2-smooth-poly-s0/summary/steps_to_goal/median|.0f⟩, max "
     "⟨entries/t2-smooth-poly-s0/summary/steps_to_goal/max|d⟩ steps. **200 steps is enough for "
     "Task 2** (the longest run takes ⟨entries/t2-smooth-poly-s0/summary/steps_to_goal/max|d⟩)"),
    # docs/TRAINING.md: its prose figures (its network table: test_the_network_table_is_the_code)
    ("docs/TRAINING.md", PHYSICS,
     "the default 2000-run dataset holds ⟨entries/t1-smooth-mono-s0/summary/samples_per_split/train|sp⟩ training samples"),
    ("docs/TRAINING.md", PHYSICS,
     "(⟨entries/t1-steady-poly-s0/summary/reached_fraction|%.1f⟩ % of 2000 poly runs of seed 0 reach "
     "1 mm / 0.5°, against ⟨entries/t1-smooth-mono-s0/summary/reached_fraction|%.0f⟩ % for 'smooth'"),
    ("docs/TRAINING.md", "docs/training/bench_train.json",
     "commit ⟨provenance/commit|⟩, ⟨machine/cpu|⟩, ⟨provenance/date|⟩, batch ⟨batch_size|d⟩, "
     "⟨threads|d⟩ threads; load average ⟨load_average_1min_at_end|.1f⟩"),
    ("docs/TRAINING.md", "docs/training/bench_train.json",
     "| network | MFLOP / sample | samples/s (best) | of the best 2048³ matmul "
     "(⟨matmul_flops_per_s|G⟩ GFLOP/s) | |---|---|---|---| "
     "| baseline | ⟨baseline/flops_per_sample|M⟩ | ⟨baseline/samples_per_s|sp⟩ | ⟨baseline/flops_ratio|.2f⟩ | "
     "| max pooling + dropout | ⟨maxpool+dropout/flops_per_sample|M⟩ | "
     "⟨maxpool+dropout/samples_per_s|sp⟩ | ⟨maxpool+dropout/flops_ratio|.2f⟩ |"),
    # docs/SCALE.md: one machine against Ray's local workers
    *(
        ("docs/SCALE.md", "docs/scale/ray_local.json",
         f"| ⟨entries/{key}/summary/wall_seconds|.1f⟩ | ⟨entries/{key}/summary/setup_seconds|.1f⟩ "
         f"| ⟨entries/{key}/summary/control_steps_per_s|sp⟩ |")
        for key in ("threads-1", "ray-local-1", "ray-local-2")
    ),
]  # fmt: skip
CHECKS += [("docs/EXPERT.md", source, "\n".join(rows)) for source, rows in EXPERT_TABLES.values()]


def _load(path: str):
    record = json.loads((ROOT / path).read_text())
    if path == TOOLS:
        record = {**record, **_tool_rows(record)}
    if path == UNICYCLE:
        record = {**record, **_unicycle_rows(record)}
    return record


_LABEL_KEYS = {"max|omega|": "max_abs_omega", "median|omega|": "median_abs_omega",
               "max|v|": "max_abs_v", "max jump omega": "max_jump", "jumps > 0.5 %": "jumps_pct",
               "flips %": "flips_pct"}  # fmt: skip


_LEARNER_TAIL = {"near": r"states within 2 cm: ([\d.]+)", "near_median_abs_omega": r"median \|omega\| ([\d.]+)",
                 "near_above_1": r"\|omega\| > 1 rad/s ([\d.]+)"}  # fmt: skip


def _tool_rows(record) -> dict:
    """The rows `tools/expert_eval.py` printed, by command ("offpath --kind disc" ->
    "offpath_--kind_disc"): each row its summary dict, plus the learner's tail figures; and
    the label grids as labels/<box>/<expert>/<figure>."""
    import ast

    rows, labels = {}, []
    for command, entry in record["entries"].items():
        key = command.removeprefix("python tools/expert_eval.py ").replace(" ", "_")
        if key == "labels":
            for line in entry["stdout"]:
                if not line.startswith(" "):
                    labels.append({})
                    continue
                name, figures = re.match(r"\s+(\S+(?: \(entered\))?)\s+(.*)", line).groups()
                labels[-1][name] = {
                    short: float(re.search(re.escape(long) + r" (-?[\d.]+)", figures)[1])
                    for long, short in _LABEL_KEYS.items()
                }
            continue
        rows[key] = []
        for line in entry["stdout"]:
            head, rest = line.split(": {", 1)
            depth, end = 1, 0
            while depth:
                depth += {"{": 1, "}": -1}.get(rest[end], 0)
                end += 1
            row = ast.literal_eval("{" + rest[:end])
            for name, pattern in _LEARNER_TAIL.items():
                if found := re.search(pattern, rest[end:]):
                    row[name] = float(found[1])
            rows[key].append({"name": head, **row})
    return {"labels": labels, "rows": rows}


def _unicycle_rows(record) -> dict:
    """`tools/unicycle_study.py`'s printed rows: variants/<i>/<figure>, sweep/<i>/<figure>."""
    variants = []
    for line in record["entries"]["variants"]["stdout"][1:]:
        m = re.search(
            r"reached\s+([\d.]+) % \(\s*(\d+) misses\)\s+median\s+([\d.]+)\s+max\s+(\d+)"
            r"\s+through station\s+([\d.]+) %",
            line,
        )
        variants.append(dict(zip(("reached", "misses", "median", "max", "through"),
                                 map(float, m.groups()), strict=True)))  # fmt: skip
    sweep = []
    for line in record["entries"]["sweep"]["stdout"][1:]:
        m = re.search(r"hysteresis\s+([\d.]+) m:\s+(\d+) misses,\s+(\d+) runs", line)
        sweep.append(
            dict(zip(("hysteresis", "misses", "switching"), map(float, m.groups()), strict=True))
        )
    return {"variants": variants, "sweep": sweep}


@pytest.mark.parametrize(("doc", "source", "text"), CHECKS)
def test_the_doc_quotes_its_source(doc, source, text):
    expected = one_line(render(text, _load(source)))
    page = one_line((ROOT / doc).read_text())
    assert expected in page, f"{doc} should say {expected!r} ({source})"


def test_every_source_names_its_command_commit_machine_and_date():
    for source in sorted({source for _, source, _ in CHECKS}):
        record = _load(source)
        made = record.get("provenance", record)
        assert {"commit", "cpu", "date"} <= set(made), source
        assert made["commit"] not in ("", "unknown"), source
        commands = (
            [made.get("command")]
            if "command" in made
            else [
                row.get("command") for row in record.get("rows") or record.get("entries").values()
            ]
        )  # one command for the file, or one for each of its rows
        assert commands and all(commands), source


def test_the_network_table_is_the_code():
    """docs/TRAINING.md's parameter counts and training MFLOP per sample, computed afresh."""
    from training.net.build import build_model, parameter_count, training_flops
    from training.net.config import ModelConfig, PoseNetConfig

    page = (ROOT / "docs" / "TRAINING.md").read_text()
    rows = {
        '`baseline` | `("baseline")`': ModelConfig("baseline"),
        '`maxpool` | `("maxpool")`': ModelConfig("maxpool"),
        '`task2` | `("maxpool", 0.5, goal_conditioned=True)`': ModelConfig(
            "maxpool", 0.5, goal_conditioned=True
        ),
        '`task2@pose` (ours) | `PoseNetConfig("maxpool")`': PoseNetConfig("maxpool"),
    }
    for row, config in rows.items():
        count = f"{parameter_count(build_model(config)):,}".replace(",", " ")
        found = re.search(re.escape(row) + r" \| ([\d ]+) \|[^|]*\|[^|]*\| ([\d.]+) \|", page)
        assert found, row
        assert found[1].strip() == count, (row, found[1], count)
        assert found[2] == f"{training_flops(config) / 1e6:.2f}", (row, found[2])


def test_the_gym_example_prints_what_the_page_says():
    """docs/GYM.md's first example loop (without rendering: the same physics) and its line."""
    gym = pytest.importorskip("gymnasium")
    import marxbot_mj.gym  # noqa: F401

    page = (ROOT / "docs" / "GYM.md").read_text()
    said = re.search(r"It prints `(\d+) steps, terminated (\w+), docked (\w+), ([\d.]+) mm", page)
    env = gym.make("marxbot_mj/FixedGoal-v0", station="poly")
    obs, info = env.reset(seed=0)
    steps = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(info["expert_action"])
        steps += 1
        if terminated or truncated:
            break
    env.close()
    assert said.groups() == (
        str(steps), str(terminated), str(info["is_success"]),
        f"{info['position_error'] * 1000:.2f}",
    )  # fmt: skip


def test_the_gym_page_names_the_episode_defaults():
    from marxbot_mj.episode.rules import EpisodeConfig

    page = (ROOT / "docs" / "GYM.md").read_text()
    assert f'| `expert` | `"{EpisodeConfig().expert}"` |' in page


def test_the_development_reports_publish_no_figures():
    """The presets' reports of before 2026-12-25 (development seed 7, no committed JSON) say
    what they were and where their text is, and quote no figure."""
    for name in ("task1-poly", "task1-mono", "task2-poly", "task2-poly-dagger", "paper"):
        report = (ROOT / "docs" / "results" / name / "report.md").read_text()
        assert (
            "development" in report and f"git show 04d2475:docs/results/{name}/report.md" in report
        )
        assert not re.search(r"\d\s*(%|mm|cm|°)", report), name
    readme = (ROOT / "docs" / "results" / "README.md").read_text()
    assert "**predates every recipe and expert change since**" in readme


def test_the_layer_rules_are_the_tests():
    """docs/EXTENDING.md's limits are tests/test_layers.py's."""
    rules = (ROOT / "tests" / "test_layers.py").read_text()
    page = re.sub(r"\s+", " ", (ROOT / "docs" / "EXTENDING.md").read_text())
    lines = re.search(r"MAX_LINES = (\d+)", rules)[1]
    top = dict(re.findall(r'"(\w+)": (\d+)', re.search(r"MAX_TOP_LEVEL = \{(.*)\}", rules)[1]))
    assert (
        f"a module over {lines} lines, and on more than {top['marxbot_mj']} modules directly in "
        f"`marxbot_mj/` or {top['training']} in `training/`" in page
    )
