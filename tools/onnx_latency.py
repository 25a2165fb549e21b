"""Decision latency of the released controllers, torch against onnxruntime, on this machine
(docs/ONNX.md): one thread each, 1000 decisions after 100 of warm-up, on a real scan.

    python tools/onnx_latency.py --json docs/onnx/latency.json
    python tools/onnx_latency.py --cards docs/onnx/latency.json   # each card's "## Cost" section

Two measures per runtime: `raw_batch1`, one row through the network (torch: scan_features, the
forward pass and the clamp, as NetworkPolicy does them; onnxruntime: the exported graph, which
holds all three); `policy_call`, one run's decision through the policy object as the runner
calls it (NetworkPolicy / OnnxPolicy: the row padded to one 64-row chunk). Also the parameter
count and the multiply-accumulates and FLOPs per decision (training.net.build).
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from marxbot_mj.data.dataset import Dataset  # noqa: E402
from marxbot_mj.episode.rules import EpisodeConfig  # noqa: E402
from marxbot_mj.expert.law import clamp_keeping_curvature  # noqa: E402
from marxbot_mj.runner.generate import GenerateConfig, generate  # noqa: E402
from marxbot_mj.world.constants import MAX_WHEEL_SPEED  # noqa: E402
from training.fit.data import goal_features, scan_features  # noqa: E402
from training.net.build import forward_macs, parameter_count  # noqa: E402
from training.stages.onnx_policy import OnnxPolicy, export_policy  # noqa: E402
from training.stages.policy import NetworkPolicy  # noqa: E402

WARMUP, DECISIONS = 100, 1000
CARD_BEFORE = "## Data and training"  # the card section the cost section goes before


def released() -> list[str]:
    """The released controllers: every folder of models/ that holds a checkpoint."""
    return sorted(p.parent.name for p in (ROOT / "models").glob("*/checkpoint.safetensors"))


def cost_table(record: dict) -> str:
    rows = ["| model | parameters | MACs per pass | MACs per decision | FLOPs per decision |",
            "|---|---|---|---|---|"]  # fmt: skip
    for name, m in record["models"].items():
        flops = m["flops_per_decision"] / 1e6
        rows.append(f"| `models/{name}` | {m['parameters']:,} | {m['macs_per_pass']:,} | "
                    f"{m['macs_per_decision']:,} | {flops:.3g} M |")  # fmt: skip
    return "\n".join(rows)


def _ms(value: float) -> str:
    return f"{value:.3g} ms"


def latency_table(record: dict) -> str:
    rows = ["| model | runtime | batch 1 p50 | batch 1 p99 | policy call p50 | policy call p99 |",
            "|---|---|---|---|---|---|"]  # fmt: skip
    for name, m in record["models"].items():
        for runtime in ("torch", "onnxruntime"):
            raw, call = m[runtime]["raw_batch1"], m[runtime]["policy_call"]
            rows.append(f"| {name} | {runtime} | {_ms(raw['p50_ms'])} | {_ms(raw['p99_ms'])} | "
                        f"{_ms(call['p50_ms'])} | {_ms(call['p99_ms'])} |")  # fmt: skip
    return "\n".join(rows)


def card_section(record: dict, name: str) -> str:
    """A released controller's card section: its size and cost per decision and its latency,
    from the committed measurement."""
    m = record["models"][name]
    lines = [
        "## Cost",
        "",
        f"{m['parameters']:,} parameters; {m['flops_per_decision'] / 1e6:.3g} M FLOPs per "
        f"decision ({m['macs_per_decision']:,} multiply-accumulates). Decision latency on one "
        f"thread, p50 / p99 (`{record['command']}`, {record['cpu']}, {record['date'][:10]}, "
        f"commit {record['commit']}; docs/ONNX.md); the runner pads a decision to one 64-row "
        "chunk:",
        "",
        "| runtime | one row through the network | one run's decision through the policy |",
        "|---|---|---|",
    ]
    for runtime in ("torch", "onnxruntime"):
        raw, call = m[runtime]["raw_batch1"], m[runtime]["policy_call"]
        lines.append(f"| {runtime} | {_ms(raw['p50_ms'])} / {_ms(raw['p99_ms'])} | "
                     f"{_ms(call['p50_ms'])} / {_ms(call['p99_ms'])} |")  # fmt: skip
    return "\n".join(lines) + "\n\n"


def write_cards(record: dict) -> None:
    for name in record["models"]:
        card_path = ROOT / "models" / name / "README.md"
        card = card_path.read_text()
        section = card_section(record, name)
        if "\n## Cost\n" in card:  # replace the earlier one
            start = card.index("\n## Cost\n") + 1
            end = card.index("\n## ", start + 1) + 1
            card = card[:start] + section + card[end:]
        else:
            at = card.index(CARD_BEFORE)
            card = card[:at] + section + card[at:]
        card_path.write_text(card)


def cpu_name() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


def timed(call) -> dict[str, float]:
    for _ in range(WARMUP):
        call()
    seconds = np.empty(DECISIONS)
    for i in range(DECISIONS):
        start = time.perf_counter()
        call()
        seconds[i] = time.perf_counter() - start
    ms = seconds * 1e3
    return {
        "p50_ms": round(float(np.percentile(ms, 50)), 4),
        "p99_ms": round(float(np.percentile(ms, 99)), 4),
        "mean_ms": round(float(ms.mean()), 4),
    }


def torch_raw(policy: NetworkPolicy, obs) -> callable:
    model = policy.model

    @torch.inference_mode()
    def call():
        scan = torch.from_numpy(scan_features(obs.scan_distance, obs.scan_colour)).transpose(1, 2)
        goal = torch.from_numpy(obs.goal) if policy.is_goal_conditioned else None
        wheels = model(scan, goal)
        if policy.keeps_curvature:
            return clamp_keeping_curvature(wheels.double().numpy(), MAX_WHEEL_SPEED)
        return wheels.clamp(-MAX_WHEEL_SPEED, MAX_WHEEL_SPEED).double().numpy()

    return call


def costs(policy: NetworkPolicy) -> dict[str, int]:
    config = policy.model.config
    macs = forward_macs(config)
    copies = config.estimate_turns if config.estimates_pose else 1  # the averaged turned scans
    trunk = ("conv", "fc1", "fc2", "pose")
    per_decision = sum(m * (copies if k.startswith(trunk) else 1) for k, m in macs.items())
    return {
        "parameters": parameter_count(policy.model),
        "macs_per_pass": sum(macs.values()),
        "estimate_turns": copies,
        "macs_per_decision": per_decision,
        "flops_per_decision": 2 * per_decision,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, help="write the figures here")
    parser.add_argument("--cards", type=Path, help="a record: write its figures into the cards")
    args = parser.parse_args()
    if args.cards:
        write_cards(json.loads(args.cards.read_text()))
        return 0
    torch.set_num_threads(1)
    result = {
        "command": "python tools/onnx_latency.py" + (f" --json {args.json}" if args.json else ""),
        "commit": subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
        ).stdout.strip(),  # fmt: skip
        "cpu": cpu_name(),
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "torch": torch.__version__,
        "onnxruntime": __import__("onnxruntime").__version__,
        "threads": 1,
        "warmup": WARMUP,
        "decisions": DECISIONS,
        "models": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        for name in released():
            network = NetworkPolicy.from_checkpoint(ROOT / "models" / name)
            trained = network.info["dataset"]
            episode = EpisodeConfig(task=trained["task"], station=trained["station"])
            data = Path(tmp) / name
            generate(GenerateConfig(episode, runs=1, seed=5), data, progress=False)
            steps = Dataset.open(data).steps(keys=["scan_distance", "scan_colour", "goal_pose"])
            row = len(steps["scan_distance"]) // 2  # a scan from mid-run
            obs = SimpleNamespace(
                scan_distance=steps["scan_distance"][row : row + 1],
                scan_colour=steps["scan_colour"][row : row + 1],
                goal=goal_features(steps["goal_pose"][row : row + 1]),
            )
            onnx_file = export_policy(ROOT / "models" / name, Path(tmp) / f"{name}.onnx")["out"]
            exported = OnnxPolicy(onnx_file)
            feed = {"scan_distance": obs.scan_distance, "scan_colour": obs.scan_colour,
                    "goal": obs.goal}  # fmt: skip
            network.reset(1)
            exported.reset(1)
            result["models"][name] = {
                **costs(network),
                "torch": {
                    "raw_batch1": timed(torch_raw(network, obs)),
                    "policy_call": timed(lambda n=network, o=obs: n(o)),
                },  # fmt: skip
                "onnxruntime": {
                    "raw_batch1": timed(lambda e=exported, f=feed: e.run(f)),
                    "policy_call": timed(lambda e=exported, o=obs: e(o)),
                },  # fmt: skip
            }
            print(name, json.dumps(result["models"][name]), flush=True)
    text = json.dumps(result, indent=2) + "\n"
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text)
    print(text)
    return 0


def speedup(record: dict) -> tuple[float, float]:
    """The range over the models of torch's batch-1 p50 over onnxruntime's."""
    ratios = [m["torch"]["raw_batch1"]["p50_ms"] / m["onnxruntime"]["raw_batch1"]["p50_ms"]
              for m in record["models"].values()]  # fmt: skip
    return min(ratios), max(ratios)


if __name__ == "__main__":
    sys.exit(main())
