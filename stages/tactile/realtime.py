"""Real-time tactile directionality (3.3.7): one BioTac frame in, a direction out.

The estimator keeps the stable-grasp baseline, makes the tactile image, runs the direction CNN
and the MVE network, and reports the direction with its uncertainty, but only while the sum of
the electrode-change derivatives over the previous 100 ms exceeds a threshold (the
dissertation's gate against reacting when nothing happens; we sum the absolute 100 ms change
of each electrode, since signed derivatives of compressed and bulging electrodes cancel). A
context rule acts only when the
direction is within +-15 degrees of a target (release when the box is pulled distally).

Library code: numpy and torch, no engine, no simulator. ``mfm replay SESSION.mcap [--models
FILE]`` (or ``python -m stages.tactile.realtime``) replays a recorded session and prints a
timeline of decisions and the latency distribution.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from stages.tactile.images import TactileImager, check_electrodes


@dataclass
class Estimate:
    time_ns: int
    active: bool               # the derivative gate is open
    angle_deg: float | None    # object direction, [0, 360)
    uncertainty_deg: float | None
    act: bool                  # the context rule fires
    latency_ms: float


class DirectionEstimator:
    """Streaming estimator over one sensor's electrode frames (19 counts each)."""

    def __init__(self, mean_net, var_net=None, *, baseline_frames: int = 250,
                 gate_window: int = 10, gate_threshold: float = 400.0, confidence: float = 0.9,
                 target_deg: float = 0.0, tolerance_deg: float = 15.0):
        from stages.tactile.evaluation import z_value

        self.nets = FastNets([mean_net] if var_net is None else [mean_net, var_net])
        self.has_var = var_net is not None
        self.imager = TactileImager()
        self.baseline_frames = baseline_frames
        self.base: list[np.ndarray] = []
        self.baseline: np.ndarray | None = None
        self.history: deque[np.ndarray] = deque(maxlen=gate_window + 1)
        self.gate_threshold = gate_threshold
        self.confidence = confidence
        self.z = float(z_value(confidence))
        self.target, self.tolerance = target_deg, tolerance_deg

    def rebaseline(self) -> None:
        """Start collecting a new baseline (after a regrasp)."""
        self.base, self.baseline = [], None
        self.history.clear()

    def update(self, time_ns: int, electrodes: np.ndarray) -> Estimate:
        t0 = time.perf_counter()
        e = np.asarray(check_electrodes(electrodes, f"DirectionEstimator.update at {time_ns} ns",
                                        single=True), dtype=np.float64)
        if self.baseline is None:
            self.base.append(e)
            if len(self.base) >= self.baseline_frames:
                self.baseline = np.mean(self.base, axis=0)
            return Estimate(time_ns, False, None, None, False, _ms(t0))
        change = self.baseline - e  # impedance change: raw counts fall under compression
        self.history.append(change)
        # the electrode derivatives summed over the last 100 ms, over the whole pad: the
        # total absolute change of the 19 electrodes since 100 ms ago (noise alone: ~110)
        active = len(self.history) == self.history.maxlen and float(
            np.abs(change - self.history[0]).sum()) >= self.gate_threshold
        if not active:
            return Estimate(time_ns, False, None, None, False, _ms(t0))
        out = self.nets(self.imager(change)[None])
        s, c = float(out[0][0]), float(out[0][1])
        angle = math.degrees(math.atan2(s, c)) % 360.0
        unc = uncertainty_one(s, c, float(out[1][0]), float(out[1][1]), self.z) \
            if self.has_var else None
        off = (angle - self.target + 180.0) % 360.0 - 180.0
        return Estimate(time_ns, True, angle, unc, abs(off) <= self.tolerance, _ms(t0))


class FastNets:
    """Trained TactileCNNs (eval mode) sharing one input image, as float32 numpy, one image at a
    time: the real-time path's direction CNN and MVE network in lockstep.

    Batch norm and the input scale are folded into the convolutions, and each convolution is one
    matrix product W (C_out x 16 C_in) @ G (16 C_in x positions), where G gathers the 4x4 patches
    of the padded input with an index array computed once, so the product comes out
    channel-first, ready for the next layer. The networks share the first layer's patches (one
    product with their filters stacked) and run the later layers as one stacked product, and
    every intermediate lives in a buffer allocated once: at this size the per-call overhead of
    numpy (and far more so torch) costs as much as the arithmetic. Same outputs as the torch
    models."""

    def __init__(self, nets, size: int = 20):
        nets = [n.eval() for n in nets]
        self.direction = [n.head == "direction" for n in nets]
        n, c_in, h = len(nets), int(nets[0].conv1.weight.shape[1]), size
        folded = [_folded(net) for net in nets]  # per net: [(W, b)] * 3, W (C_out, 16 C_in)
        self.steps = []
        nxt = np.zeros((c_in, h + 2, h + 2), np.float32)  # the first layer's padded input
        self.input = nxt[:, 1:-1, 1:-1]
        for li in range(3):
            pad = nxt
            c_out, ho = folded[0][li][0].shape[0], (h + 2 - 4) // 2 + 1
            idx = _patch_index(c_in, h + 2, ho)
            ws, bs = [f[li][0] for f in folded], [f[li][1][:, None] for f in folded]
            if li == 0:  # one input for all networks: one product, filters stacked
                w, b = np.concatenate(ws), np.concatenate(bs)
                y = np.empty((n * c_out, ho * ho), np.float32)
                flat, axis, gat = pad.reshape(-1), 0, np.empty(idx.shape, np.float32)
            else:        # each network its input: one stacked product
                w, b = np.stack(ws), np.stack(bs)
                y = np.empty((n, c_out, ho * ho), np.float32)
                flat, axis = pad.reshape(n, -1), 1
                gat = np.empty((n,) + idx.shape, np.float32)
            tmp = np.empty(y.shape, np.float32)
            shape = (n, c_out, ho, ho)
            if li < 2:
                nxt = np.zeros((n, c_out, ho + 2, ho + 2), np.float32)
                out = nxt[:, :, 1:-1, 1:-1]
            else:
                self.act = np.empty((n, c_out * ho * ho), np.float32)  # the flattened last conv
                out = self.act.reshape(shape)
            self.steps.append((flat, idx, axis, gat, np.ascontiguousarray(w, np.float32),
                               y, np.ascontiguousarray(b, np.float32), tmp, y.reshape(shape),
                               tmp.reshape(shape), out))
            c_in, h = c_out, ho
        self.fc_w = np.ascontiguousarray(
            np.stack([net.fc.weight.detach().numpy() for net in nets]), np.float32)
        self.fc_b = np.stack([net.fc.bias.detach().numpy() for net in nets]).astype(np.float32)

    def __call__(self, image: np.ndarray) -> list[np.ndarray]:
        """(C, 20, 20) image -> each network's 2 outputs (unit (sin, cos), or variances)."""
        self.input[...] = image
        for flat, idx, axis, gat, w, y, b, tmp, y4, tmp4, nxt in self.steps:
            np.take(flat, idx, axis=axis, out=gat)
            np.matmul(w, gat, out=y)
            np.add(y, b, out=y)
            np.multiply(y, 0.01, out=tmp)
            np.maximum(y4, tmp4, out=nxt)  # leaky ReLU (slope 0.01 < 1)
        out = np.matmul(self.fc_w, self.act[:, :, None])[:, :, 0] + self.fc_b
        return [o / max(math.sqrt(float(o @ o)), 1e-12) if d else np.exp(o)
                for d, o in zip(self.direction, out, strict=True)]


class FastCNN:
    """One trained TactileCNN through :class:`FastNets`: (C, 20, 20) image -> its 2 outputs."""

    def __init__(self, net, size: int = 20):
        self.nets = FastNets([net], size)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        return self.nets(image)[0]


def _folded(net) -> list[tuple[np.ndarray, np.ndarray]]:
    """A TactileCNN's three convolutions as (W (C_out, 16 C_in), b), in float64: the input
    scale folded into the first (the convolution is linear), batch norm into the others."""
    import torch

    layers = []
    with torch.no_grad():
        for name in ("1", "2", "3"):
            conv, bn = getattr(net, "conv" + name), getattr(net, "bn" + name, None)
            w, b = conv.weight.double().numpy(), conv.bias.double().numpy()
            if name == "1":
                w = w / float(net.scale)
            if bn is not None:
                g = (bn.weight / torch.sqrt(bn.running_var + bn.eps)).double().numpy()
                w = w * g[:, None, None, None]
                b = (b - bn.running_mean.double().numpy()) * g + bn.bias.double().numpy()
            layers.append((w.reshape(w.shape[0], -1), b))
    return layers


def _patch_index(c: int, hp: int, ho: int) -> np.ndarray:
    """(16 C, Ho * Wo) flat indices into a padded (C, hp, hp) input of the 4x4, stride 2
    patches, rows ordered (channel, ky, kx) like a torch conv weight's flattening."""
    ch, ky, kx = np.meshgrid(np.arange(c), np.arange(4), np.arange(4), indexing="ij")
    oy, ox = np.meshgrid(np.arange(ho), np.arange(ho), indexing="ij")
    rows = (ch * hp * hp + ky * hp + kx).reshape(-1, 1)
    cols = (2 * oy * hp + 2 * ox).reshape(1, -1)
    return (rows + cols).astype(np.intp)


def uncertainty_one(sin: float, cos: float, var_sin: float, var_cos: float, z: float) -> float:
    """Eq. 3.4 for one estimate in plain floats (stages.tactile.evaluation.uncertainty_deg is the
    vectorised form; at one frame its array overhead costs 50 us): the largest offset, degrees,
    of the four bound combinations' angles from the point estimate."""
    theta = math.atan2(sin, cos)
    ds, dc = z * math.sqrt(var_sin), z * math.sqrt(var_cos)
    worst = 0.0
    for s in (sin - ds, sin + ds):
        for c in (cos - dc, cos + dc):
            d = math.atan2(s, c) - theta
            worst = max(worst, abs(math.degrees(math.atan2(math.sin(d), math.cos(d)))))
    return worst


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def load_models(path: str, prefix_mean: str = "mean.", prefix_var: str = "var."):
    """A tactile.mve fold file (mean. and var. networks) or a tactile.cnn fold file."""
    import torch
    from safetensors.numpy import load_file

    from stages.tactile.cnn import TactileCNN

    tensors = load_file(path)
    has_var = any(k.startswith(prefix_var) for k in tensors)

    def build(prefix: str, head: str):
        state = {k[len(prefix):]: torch.from_numpy(v) for k, v in tensors.items()
                 if k.startswith(prefix)} if prefix else {
            k: torch.from_numpy(v) for k, v in tensors.items()}
        net = TactileCNN(in_channels=state["conv1.weight"].shape[1], head=head)
        net.load_state_dict(state)
        return net

    if has_var:
        return build(prefix_mean, "direction"), build(prefix_var, "variance")
    return build("", "direction"), None


class ReplayError(Exception):
    """A session or model file that ``mfm replay`` refuses; the message says why."""


def check_model_file(path: str) -> str | None:
    """If ``path`` lies in a workspace's run-cache (artifacts/<stage>/... or
    artifacts/cache/<key>/...), compare its SHA-256 with what the run-cache entry recorded;
    raise ReplayError on a mismatch. Returns what was checked, or None for a file outside any
    run-cache (nothing to check it against)."""
    import hashlib
    import json
    from pathlib import Path

    real = Path(path).resolve()
    for parent in real.parents:
        if parent.name == "cache" and parent.parent.name == "artifacts":
            key = real.relative_to(parent).parts[0]
            rel = real.relative_to(parent / key).as_posix()
            meta = parent / f"{key}.json"
            try:
                outputs = json.loads(meta.read_text())["outputs"]
            except (OSError, ValueError, KeyError):
                raise ReplayError(f"{path}: in the run-cache entry {key}, which has no readable "
                                  f"record {meta.name} (an incomplete entry: rerun the stage)"
                                  ) from None
            if rel not in outputs:
                raise ReplayError(f"{path}: not an output the run-cache entry {key} recorded")
            with open(real, "rb") as f:
                digest = hashlib.file_digest(f, "sha256").hexdigest()
            if digest != outputs[rel]["hash"]:
                raise ReplayError(f"{path}: SHA-256 {digest[:12]} differs from the "
                                  f"{outputs[rel]['hash'][:12]} its stage wrote (the file was "
                                  f"modified or damaged: rerun `mfm run --force` on the stage)")
            return f"matches run-cache entry {key}"
    return None


def replay(session: str, models: str, sensor_topic: str = "/biotac/left",
           allow_damaged: bool = False) -> dict:
    """Run the estimator over a recorded session; print and return the decisions.

    A damaged session (cut short, a corrupt chunk) is refused unless ``allow_damaged``, and a
    model file from a run-cache must match the hash its stage recorded (ReplayError)."""
    from stages.logs.reader import LogError, decode_biotac, decode_generic, scan_mcap

    checked = check_model_file(models)
    try:
        mean_net, var_net = load_models(models)
    except Exception as e:  # noqa: BLE001 - safetensors and torch raise their own types
        raise ReplayError(f"{models}: not a tactile.mve or tactile.cnn model file "
                          f"({type(e).__name__}: {e})") from None
    try:
        scan = scan_mcap(session, {sensor_topic, "/trial/events"})
    except LogError as e:
        raise ReplayError(str(e)) from None
    damage = scan.damage()
    if damage and not allow_damaged:
        raise ReplayError(f"{session}: {damage}; refusing a damaged log (--allow-damaged "
                          f"replays its complete part)")
    if damage:
        print(f"warning: {session}: {damage}; replaying the complete part", file=sys.stderr)
    for topic in (sensor_topic, "/trial/events"):
        if topic not in scan.topics:
            raise ReplayError(f"{session}: no topic {topic} (the file has "
                              f"{', '.join(sorted(scan.all_topics)) or 'no topics'})")
    frames = decode_biotac(scan.topics[sensor_topic].payloads)
    if frames is None:
        raise ReplayError(f"{session}, topic {sensor_topic}: BioTac messages of unequal lengths "
                          f"or frame ids (expected mfm_msgs/msg/BioTac)")
    if checked:
        print(f"models {models}: {checked}")
    est = DirectionEstimator(mean_net, var_net)
    td = scan.topics["/trial/events"]
    events = decode_generic(td.schema, scan.schemas[td.schema], td.payloads)
    stable = sorted(e.header.stamp.sec * 10**9 + e.header.stamp.nanosec
                    for e in events if e.event == "baseline_start")
    latencies, acts, active_times = [], 0, []
    g = 0
    for t, el in zip(frames["stamp"], frames["electrodes"], strict=True):
        while g < len(stable) and t >= stable[g]:
            est.rebaseline()  # each trial's stable grasp starts a new baseline
            g += 1
        r = est.update(int(t), el)
        if r.active:
            latencies.append(r.latency_ms)
            active_times.append(int(t))
        if r.act:
            acts += 1
            print(f"{t / 1e9:.2f} s  act: direction {r.angle_deg:.1f} deg "
                  f"+- {r.uncertainty_deg if r.uncertainty_deg is not None else float('nan'):.1f}")
    lat = np.array(latencies) if latencies else np.zeros(1)
    summary = {"frames": int(len(frames["stamp"])), "active_frames": len(latencies),
               "acts": acts, "latency_ms_median": float(np.median(lat)),
               "latency_ms_p99": float(np.percentile(lat, 99))}
    print(summary)
    return {**summary, "active_times_ns": active_times}


def main(argv: list[str] | None = None) -> int:
    """``mfm replay SESSION.mcap [--models FILE]``: the estimator over a recorded session.

    Exit status: 0 done; 1 the session holds no frame; 2 a file refused (missing, damaged, not
    a model, a model that differs from what its stage wrote)."""
    import argparse
    import os

    ap = argparse.ArgumentParser(prog="mfm replay", description=main.__doc__.splitlines()[0])
    ap.add_argument("session", help="a tactile session MCAP (docs/raw-logs.md)")
    ap.add_argument("--models", default="artifacts/tactile.mve@ch3/models/fold-1.safetensors",
                    help="a tactile.mve (or tactile.cnn) fold's safetensors")
    ap.add_argument("--topic", default="/biotac/left")
    ap.add_argument("--allow-damaged", action="store_true",
                    help="replay the complete part of a cut or partly corrupt log")
    args = ap.parse_args(argv)
    for path, what in ((args.session, "session"), (args.models, "models")):
        if not os.path.isfile(path):
            print(f"mfm replay: {what} file {path} not found", file=sys.stderr)
            return 2
    try:
        res = replay(args.session, args.models, args.topic, args.allow_damaged)
    except ReplayError as e:
        print(f"mfm replay: {e}", file=sys.stderr)
        return 2
    return 0 if res["frames"] else 1


if __name__ == "__main__":
    sys.exit(main())
