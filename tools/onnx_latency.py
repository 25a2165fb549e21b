"""Decision latency of the released controllers, torch against onnxruntime, on this machine
(docs/ONNX.md): one thread each, 1000 decisions after 100 of warm-up, on a real scan.

    python tools/onnx_latency.py --json docs/onnx/latency.json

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

MODELS = {"task1-poly": "fixed_goal", "task2-poly": "ring_goal"}
WARMUP, DECISIONS = 100, 1000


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
    args = parser.parse_args()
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
        for name, task in MODELS.items():
            data = Path(tmp) / name
            generate(GenerateConfig(EpisodeConfig(task=task, station="poly"), runs=1, seed=5),
                     data, progress=False)  # fmt: skip
            steps = Dataset.open(data).steps(keys=["scan_distance", "scan_colour", "goal_pose"])
            row = len(steps["scan_distance"]) // 2  # a scan from mid-run
            obs = SimpleNamespace(
                scan_distance=steps["scan_distance"][row : row + 1],
                scan_colour=steps["scan_colour"][row : row + 1],
                goal=goal_features(steps["goal_pose"][row : row + 1]),
            )
            network = NetworkPolicy.from_checkpoint(ROOT / "models" / name)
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


if __name__ == "__main__":
    sys.exit(main())
