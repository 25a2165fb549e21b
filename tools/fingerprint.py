"""Fingerprints of what users run, to show that a restructuring changed no result.

Runs the command line only (so the same script works before and after code moves) and hashes:
the arrays of small datasets (the default expert on both tasks and both stations, the demo sets,
wheel and scan noise, a learned controller's closed-loop runs), a checkpoint's tensors after a
short training, and the released controllers' metrics on a few starts. Prints one JSON object.

    python tools/fingerprint.py --work logs/fingerprint > logs/fingerprint.json

Two such files compare equal when nothing changed (float results depend on the CPU and the
numpy / MuJoCo builds: compare files made on the same machine).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import zarr
from safetensors.numpy import load_file

CLI = [sys.executable, "-m", "marxbot_cli"]
DATASETS = {
    "t1_mono": ["--runs", "24", "--seed", "3"],
    "t1_poly": ["--station", "poly", "--runs", "24", "--seed", "4"],
    "t2_mono": ["--task", "ring_goal", "--runs", "16", "--seed", "5"],
    "t2_poly": ["--task", "ring_goal", "--station", "poly", "--runs", "16", "--seed", "6"],
    "t2_replanning": ["--task", "ring_goal", "--station", "poly", "--expert", "replanning",
                      "--runs", "8", "--seed", "6"],
    "demo_circle": ["--station", "poly", "--initial-poses", "demo-circle"],
    "demo_various": ["--initial-poses", "demo-various"],
    "noise": ["--station", "poly", "--runs", "16", "--seed", "8", "--wheel-noise", "0.05",
              "--scan-noise", "0.01"],
    "near_goal_paper": ["--runs", "12", "--seed", "9", "--initial-poses", "near-goal",
                        "--expert", "paper"],
}  # fmt: skip


def run(*args: str) -> None:
    subprocess.run([*CLI, *args], check=True, stdout=subprocess.DEVNULL)


def array_digests(store: Path) -> dict[str, str]:
    group = zarr.open_group(str(store), mode="r")
    out = {}
    for prefix in ("data", "meta"):
        for key in sorted(group[prefix].array_keys()):
            a = np.ascontiguousarray(group[f"{prefix}/{key}"][:])
            text = str((a.dtype.str, a.shape)).encode() + a.tobytes()
            out[f"{prefix}/{key}"] = hashlib.sha256(text).hexdigest()[:16]
    return out


def tensor_digests(path: Path) -> dict[str, str]:
    tensors = load_file(str(path))
    return {k: hashlib.sha256(np.ascontiguousarray(v).tobytes()).hexdigest()[:16]
            for k, v in sorted(tensors.items())}  # fmt: skip


def metric_digest(path: Path) -> dict[str, object]:
    metrics = json.loads(path.read_text())
    keep = ("success_docking", "success_strict", "station_contact_fraction", "runs")
    return {side: {k: metrics[side].get(k) for k in keep}
            for side in ("expert", "learned") if side in metrics}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("logs/fingerprint"))
    work = parser.parse_args().work
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    out: dict[str, object] = {}
    for name, args in DATASETS.items():
        run("generate", *args, "--out", str(work / name), "--no-figures", "--threads", "2")
        out[name] = array_digests(work / name / "dataset.zarr")
    run("train", "--data", str(work / "t1_poly"), "--out", str(work / "train"),
        "--max-epochs", "2", "--no-progress")  # fmt: skip
    out["train_checkpoint"] = tensor_digests(work / "train" / "checkpoint.safetensors")
    for model in ("task1-poly", "task1-mono", "task2-poly"):
        folder = work / f"eval-{model}"
        run("evaluate", "--model", f"models/{model}", "--out", str(folder), "--runs", "12",
            "--seed", "31", "--no-figures", "--no-demos")  # fmt: skip
        out[f"eval_{model}"] = metric_digest(folder / "metrics.json")
        learned = next(folder.glob("learned*/dataset.zarr"), None)
        if learned is not None:
            out[f"eval_{model}_runs"] = array_digests(learned)
    json.dump(out, sys.stdout, indent=1, sort_keys=True)
    print()


if __name__ == "__main__":
    main()
