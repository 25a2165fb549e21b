"""A trained controller as one ONNX file, and `OnnxPolicy`, which drives it through onnxruntime.

`export_policy(model_dir, out)` writes the network with its input transform and its clamp in
the graph (docs/ONNX.md):

    scan_distance (N, 180) float32 m, scan_colour (N, 180, 3) uint8 RGB[, goal (N, 4) float32
    x, y m, cos, sin of the goal's yaw in the station frame: goal-conditioned networks only]
    -> wheel_speeds (N, 2) float64 m/s, left and right, clamped to +-0.30 m/s as
    `NetworkPolicy` clamps them (per wheel, or keeping the curvature for networks trained on
    `expert_command`).

An action-chunking network (training.net.chunk_net) is exported as its per-step graph, the same
inputs -> wheel_speed_chunks (N, K, 2) float64 m/s, each command clamped so; the temporal
ensemble of the overlapping chunks is state between calls, kept outside the graph by
`OnnxPolicy` with NetworkPolicy's code (training.stages.ensemble); the metadata's `chunk` and
`ensemble_decay` say how (docs/POLICIES.md).

The file's `metadata_props` say what `evaluate` needs without the checkpoint: the format and
its version, the task, the station, the training station, whether a goal is an input, the clamp,
and `info`, the checkpoint's info (model and training configs, the training dataset with its
episode dict).

The graph's transform and clamp are the torch forms of `training.fit.data.scan_features` and
`marxbot_mj.expert.law.clamp_keeping_curvature` (numpy functions cannot be traced);
tests/test_onnx_policy.py checks them against those functions.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "marxbot-mj-onnx-policy"
VERSION = 1
OPSET = 17
INPUTS = ("scan_distance", "scan_colour", "goal")
OUTPUT = "wheel_speeds"
CHUNK_OUTPUT = "wheel_speed_chunks"  # an action-chunking network's (N, K, 2)


class OnnxPolicyError(ValueError):
    """A file that is not an ONNX policy written by `export_policy`, or no onnx installed."""


def _onnx_modules() -> tuple[Any, Any]:
    try:
        import onnx
        import onnxruntime
    except ImportError as error:
        raise OnnxPolicyError(
            f"ONNX policies need onnx and onnxruntime ({error}): pip install 'marxbot-mj[onnx]'"
        ) from None
    return onnx, onnxruntime


def _graph_module(policy: Any) -> Any:
    """`policy`'s (a NetworkPolicy) network as a torch module from the raw scan to the clamped
    wheel speeds, in a form the TorchScript exporter traces with a dynamic batch."""
    import torch

    from marxbot_mj.world.constants import MAX_WHEEL_SPEED
    from training.net.scan_net import SCAN_SIZE

    model = policy.model
    model.use_fast_path = False  # the reference modules: the CPU path is a custom autograd op
    copies = getattr(model.config, "estimate_turns", 1) if model.config.estimates_pose else 1
    if copies > 1:
        # PoseNet.estimate averages the estimates of `copies` turned scans, its batch size taken
        # with len(), which a trace freezes; the same average with the batch size kept symbolic.
        estimate = type(model).estimate

        def averaged(scan: torch.Tensor, turns: torch.Tensor | None = None) -> torch.Tensor:
            if turns is not None:
                return estimate(model, scan, turns)
            ones = torch.ones_like(scan[:, 0, 0], dtype=torch.long)
            stations = [
                estimate(model, scan, ones * (k * SCAN_SIZE // copies)) for k in range(copies)
            ]
            return torch.stack(stations).mean(0)

        model.estimate = averaged

    chunk = getattr(policy, "chunk", 1)  # commands per pass (training.net.chunk_net)

    class Graph(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.model = model

        def forward(self, distance, colour, goal=None):
            # scan_features: colours / 255 (float32), distance as the fourth channel; (B, 4, 180).
            scan = torch.cat([colour.to(torch.float32) / 255.0, distance[..., None]], -1)
            if chunk > 1:  # (B, K, 2), the batch kept symbolic; clamped per command
                wheels = self.model.forward_parts(scan.transpose(1, 2), goal)[0]
                wheels = wheels.view(-1, chunk, 2)
            else:
                wheels = self.model(scan.transpose(1, 2), goal)
            if not policy.keeps_curvature:
                return wheels.clamp(-MAX_WHEEL_SPEED, MAX_WHEEL_SPEED).to(torch.float64)
            # clamp_keeping_curvature, in float64 as NetworkPolicy runs it.
            wheels = wheels.to(torch.float64)
            peak = wheels.abs().amax(-1, keepdim=True)
            limit = torch.tensor(MAX_WHEEL_SPEED, dtype=torch.float64)
            scale = torch.where(peak > limit, limit / torch.maximum(peak, limit), 1.0)
            return (wheels * scale).clamp(-MAX_WHEEL_SPEED, MAX_WHEEL_SPEED)

    return Graph().eval()


def export_policy(model_dir: str | Path, out: str | Path, *, batch: int = 64) -> dict[str, Any]:
    """Write `model_dir`'s network (a run folder, its checkpoint, or models/NAME) as the ONNX
    file `out`; return a summary (path, inputs, metadata)."""
    import torch

    from training.stages.evaluate import network_digest
    from training.stages.policy import NetworkPolicy

    onnx, _ = _onnx_modules()
    out = Path(out)
    if out.suffix != ".onnx":
        raise OnnxPolicyError(f"--out {out} must end in .onnx")
    policy = NetworkPolicy.from_checkpoint(model_dir)
    if policy.scans > 1:  # the scan-history network keeps each run's last scans between calls
        raise OnnxPolicyError(
            f"{model_dir}'s network remembers each run's last {policy.scans} scans; "
            "export-policy writes feed-forward and action-chunking networks only"
        )
    output = CHUNK_OUTPUT if policy.chunk > 1 else OUTPUT
    info = policy.info
    graph = _graph_module(policy)
    names = list(INPUTS if policy.is_goal_conditioned else INPUTS[:2])
    rng = np.random.default_rng(0)
    example = [
        torch.from_numpy(rng.uniform(0.05, 2.0, (batch, 180)).astype(np.float32)),
        torch.from_numpy(rng.integers(0, 256, (batch, 180, 3), dtype=np.uint8)),
        torch.from_numpy(rng.uniform(-1, 1, (batch, 4)).astype(np.float32)),
    ][: len(names)]
    out.parent.mkdir(parents=True, exist_ok=True)
    temporary = out.with_name(f".{out.name}.tmp")
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # the legacy exporter's deprecation and trace notes
        torch.onnx.export(
            graph, tuple(example), str(temporary), dynamo=False, opset_version=OPSET,
            input_names=names, output_names=[output],
            dynamic_axes={name: {0: "batch"} for name in [*names, output]},
        )  # fmt: skip
    proto = onnx.load(str(temporary))
    dataset = info["dataset"]
    metadata = {
        "format": FORMAT,
        "version": str(VERSION),
        "task": dataset["task"],
        "station": dataset["station"],
        "trained_on_station": dataset["station"],
        "goal_conditioned": json.dumps(policy.is_goal_conditioned),
        "clamp": "keeping_curvature" if policy.keeps_curvature else "per_wheel",
        "max_wheel_speed_m_s": "0.3",
        "source_network": network_digest(model_dir),
        "info": json.dumps(info, default=str),
    }
    if policy.chunk > 1:  # what OnnxPolicy needs to blend the chunks as NetworkPolicy does
        metadata["chunk"] = str(policy.chunk)
        metadata["ensemble_decay"] = repr(policy.ensemble.decay)
    for key, value in metadata.items():
        proto.metadata_props.add(key=key, value=value)
    proto.producer_name = "marxbot-mj export-policy"
    onnx.checker.check_model(proto)
    onnx.save(proto, str(temporary))
    temporary.replace(out)
    return {"out": str(out), "inputs": names, "output": output, **metadata, "info": None}


class OnnxPolicy:
    """`NetworkPolicy`'s interface over an exported file: `policy(obs)` -> (N, 2) float64
    wheel speeds (m/s); `reset(n)`; `is_goal_conditioned`, `info` (the checkpoint's), `digest`.

    One intra-op thread, and the rows run in chunks of exactly `ROWS_PER_PASS` (the last one
    padded), as NetworkPolicy runs them: a run's commands do not depend on the other runs.
    An action-chunking file's chunks are blended per slot as NetworkPolicy blends them
    (`reset_slots`; obs.run, obs.step)."""

    def __init__(self, path: str | Path):
        from training.stages.ensemble import TemporalEnsemble
        from training.stages.policy import ROWS_PER_PASS

        onnx, ort = _onnx_modules()

        path = Path(path)
        if not path.is_file():
            raise OnnxPolicyError(f"no ONNX policy at {path}; write one with `marxbot-mj "
                                  f"export-policy MODEL_DIR --out {path}`")  # fmt: skip
        try:
            proto = onnx.load(str(path), load_external_data=False)
        except Exception as error:  # protobuf raises several types for a file of another kind
            raise OnnxPolicyError(f"{path} is not an ONNX file ({type(error).__name__})") from None
        metadata = {p.key: p.value for p in proto.metadata_props}
        if metadata.get("format") != FORMAT or "info" not in metadata:
            raise OnnxPolicyError(
                f"{path} is an ONNX file but not a marxbot-mj policy (no {FORMAT} metadata): "
                "write one with `marxbot-mj export-policy MODEL_DIR --out FILE.onnx`"
            )
        if metadata.get("version") != str(VERSION):
            raise OnnxPolicyError(
                f"{path} is ONNX policy version {metadata.get('version')}; this code reads "
                f"{VERSION}: export it again"
            )
        self.path = path
        self.metadata = metadata
        self.info = json.loads(metadata["info"])
        self.is_goal_conditioned = json.loads(metadata["goal_conditioned"])
        self.keeps_curvature = metadata["clamp"] == "keeping_curvature"
        self.digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
        self.rows_per_pass = ROWS_PER_PASS
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        self.session = ort.InferenceSession(
            proto.SerializeToString(), options, providers=["CPUExecutionProvider"]
        )
        self.input_names = [i.name for i in self.session.get_inputs()]
        self.chunk = int(metadata.get("chunk", 1))
        self.history = self.chunk  # steps of memory (a DAgger mixture reads it)
        self.output = CHUNK_OUTPUT if self.chunk > 1 else OUTPUT
        self.ensemble = None
        if self.chunk > 1:
            self.ensemble = TemporalEnsemble(self.chunk, float(metadata["ensemble_decay"]))

    def reset(self, n_runs: int) -> None:
        """Start of a batch of runs: an action-chunking file forgets every slot's chunks."""
        self.n_runs = n_runs
        if self.ensemble is not None:
            self.ensemble.allocate(n_runs)

    def reset_slots(self, slots: np.ndarray) -> None:
        """New runs start in `slots`: their chunks start afresh."""
        if self.ensemble is not None:
            self.ensemble.forget(slots)

    def run(self, feed: dict[str, np.ndarray]) -> np.ndarray:
        """The graph on one batch of raw inputs (any size), as it is."""
        return self.session.run([self.output], {k: feed[k] for k in self.input_names})[0]

    def __call__(self, obs: Any) -> np.ndarray:
        from training.stages.policy import chunked_rows  # loaded with ROWS_PER_PASS already

        rows, padded = chunked_rows(obs, self.rows_per_pass)
        speeds = np.zeros((len(obs.scan_distance), 2))
        if len(rows) == 0:
            return speeds
        chunk = self.rows_per_pass
        if np.asarray(obs.scan_colour).dtype != np.uint8:
            raise TypeError(
                f"scan_colour must be uint8 RGB, got {np.asarray(obs.scan_colour).dtype}"
            )
        feed = {
            "scan_distance": np.asarray(obs.scan_distance, dtype=np.float32)[padded],
            "scan_colour": np.ascontiguousarray(np.asarray(obs.scan_colour)[padded]),
        }
        if self.is_goal_conditioned:
            feed["goal"] = np.asarray(obs.goal, dtype=np.float32)[padded]
        out = [
            self.run({k: v[start : start + chunk] for k, v in feed.items()})
            for start in range(0, len(padded), chunk)
        ]
        wheels = np.concatenate(out)[: len(rows)]
        if self.ensemble is not None:  # the graph clamped each command; their blend is within
            from marxbot_mj.world.constants import MAX_WHEEL_SPEED

            wheels = np.clip(self.ensemble(obs, rows, wheels), -MAX_WHEEL_SPEED, MAX_WHEEL_SPEED)
        speeds[rows] = wheels
        return speeds


def is_onnx_path(path: str | Path) -> bool:
    return Path(path).suffix == ".onnx"
