"""What the checksum rule costs: opening a dataset with and without verifying every block.

    python tools/verify_cost.py --runs 2000 --json docs/reliability/verify_cost.json

Generates a dataset of RUNS expert runs (seed 0) in a temporary folder, then times, REPEAT times
each, `Dataset.open(verify=False)` (the layout and the records only), `Dataset.open()` (every
block against its SHA-256, what every reader now does) and reading every step array once (what
training does next); prints the medians and writes them with the command, commit, CPU and date.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path


def _median(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    return round(statistics.median(times), 3)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=2000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    from marxbot_mj.data.dataset import Dataset
    from marxbot_mj.data.provenance import provenance
    from marxbot_mj.episode.runs import GenerateConfig
    from marxbot_mj.runner.generate import generate

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "data"
        generate(GenerateConfig(runs=args.runs, seed=0), folder, progress=False)
        layout = _median(lambda: Dataset.open(folder, verify=False), args.repeat)
        verified = _median(lambda: Dataset.open(folder), args.repeat)
        read = _median(lambda: Dataset.open(folder, verify=False).steps(), args.repeat)
        steps = Dataset.open(folder).num_steps
    record = {
        **provenance(),  # the command as typed, below, since this is no marxbot-mj command
        "command": " ".join(["python tools/verify_cost.py", *sys.argv[1:]]),
        "runs": args.runs,
        "steps": steps,
        "open_layout_only_s": layout,
        "open_verified_s": verified,
        "read_every_step_s": read,
        "verify_cost_s": round(verified - layout, 3),
    }
    from marxbot_mj.data.output import publish_record

    publish_record(record, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
