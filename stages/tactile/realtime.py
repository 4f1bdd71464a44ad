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

from stages.tactile.images import TactileImager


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
        self.mean_net = FastCNN(mean_net)
        self.var_net = FastCNN(var_net) if var_net is not None else None
        self.imager = TactileImager()
        self.baseline_frames = baseline_frames
        self.base: list[np.ndarray] = []
        self.baseline: np.ndarray | None = None
        self.history: deque[np.ndarray] = deque(maxlen=gate_window + 1)
        self.gate_threshold = gate_threshold
        self.confidence = confidence
        self.target, self.tolerance = target_deg, tolerance_deg

    def rebaseline(self) -> None:
        """Start collecting a new baseline (after a regrasp)."""
        self.base, self.baseline = [], None
        self.history.clear()

    def update(self, time_ns: int, electrodes: np.ndarray) -> Estimate:
        t0 = time.perf_counter()
        e = np.asarray(electrodes, dtype=np.float64)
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
        x = self.imager(change)[None]
        sc = self.mean_net(x)
        var = self.var_net(x) if self.var_net is not None else None
        angle = math.degrees(math.atan2(sc[0], sc[1])) % 360.0
        unc = None
        if var is not None:
            from stages.tactile.cnn import uncertainty_deg

            unc = float(uncertainty_deg(sc[:1], sc[1:], var[:1], var[1:], self.confidence)[0])
        off = (angle - self.target + 180.0) % 360.0 - 180.0
        return Estimate(time_ns, True, angle, unc, abs(off) <= self.tolerance, _ms(t0))


class FastCNN:
    """A trained TactileCNN (eval mode) as plain float32 numpy for one image at a time.

    Batch norm is folded into the convolutions and each convolution is one matrix product
    W (C_out x 16 C_in) @ G (16 C_in x positions), where G gathers the 4x4 patches of the padded
    input with an index array computed once: the product comes out channel-first, ready for the
    next layer, and the gather costs a fraction of a strided im2col copy. For a single 20 x 20
    image this is several times faster than torch's kernels (their per-call overhead dominates at
    this size). Same outputs as the torch model."""

    def __init__(self, net, size: int = 20):
        import torch

        net = net.eval()
        self.head = net.head
        self.scale = float(net.scale)
        self.layers = []
        c_in, h = int(net.conv1.weight.shape[1]), size
        with torch.no_grad():
            for conv, bn in ((net.conv1, None), (net.conv2, net.bn2), (net.conv3, net.bn3)):
                w = conv.weight.double().numpy()
                b = conv.bias.double().numpy()
                if bn is not None:
                    g = (bn.weight / torch.sqrt(bn.running_var + bn.eps)).double().numpy()
                    w = w * g[:, None, None, None]
                    b = (b - bn.running_mean.double().numpy()) * g + bn.bias.double().numpy()
                c_out = w.shape[0]
                ho = (h + 2 - 4) // 2 + 1
                buf = np.zeros((c_in, h + 2, h + 2), np.float32)   # zero border = padding 1
                self.layers.append((np.ascontiguousarray(w.reshape(c_out, -1), np.float32),
                                    b.astype(np.float32)[:, None], buf,
                                    self._patch_index(c_in, h + 2, ho), ho))
                c_in, h = c_out, ho
            self.fc_w = np.ascontiguousarray(net.fc.weight.numpy(), np.float32)
            self.fc_b = net.fc.bias.numpy().astype(np.float32)

    @staticmethod
    def _patch_index(c: int, hp: int, ho: int) -> np.ndarray:
        """(16 C, Ho * Wo) flat indices into a padded (C, hp, hp) input of the 4x4, stride 2
        patches, rows ordered (channel, ky, kx) like a torch conv weight's flattening."""
        ch, ky, kx = np.meshgrid(np.arange(c), np.arange(4), np.arange(4), indexing="ij")
        oy, ox = np.meshgrid(np.arange(ho), np.arange(ho), indexing="ij")
        rows = (ch * hp * hp + ky * hp + kx).reshape(-1, 1)
        cols = (2 * oy * hp + 2 * ox).reshape(1, -1)
        return (rows + cols).astype(np.intp)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """(C, 20, 20) image -> the 2 outputs (unit (sin, cos), or variances)."""
        x = np.asarray(image, dtype=np.float32) / self.scale
        for w, b, buf, idx, ho in self.layers:
            buf[:, 1:-1, 1:-1] = x
            y = w @ buf.reshape(-1)[idx] + b
            x = np.where(y > 0, y, 0.01 * y).reshape(-1, ho, ho)   # leaky ReLU
        out = self.fc_w @ x.reshape(-1) + self.fc_b
        if self.head == "direction":
            return out / max(float(np.linalg.norm(out)), 1e-12)
        return np.exp(out)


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


def replay(session: str, models: str, sensor_topic: str = "/biotac/left") -> dict:
    """Run the estimator over a recorded session; print and return the decisions."""
    from stages.logs.reader import decode_biotac, scan_mcap

    mean_net, var_net = load_models(models)
    scan = scan_mcap(session, {sensor_topic, "/trial/events"})
    frames = decode_biotac(scan.topics[sensor_topic].payloads)
    est = DirectionEstimator(mean_net, var_net)
    from stages.logs.reader import decode_generic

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
    """``mfm replay SESSION.mcap [--models FILE]``: the estimator over a recorded session."""
    import argparse

    ap = argparse.ArgumentParser(prog="mfm replay", description=main.__doc__)
    ap.add_argument("session", help="a tactile session MCAP (docs/raw-logs.md)")
    ap.add_argument("--models", default="artifacts/tactile.mve@ch3/models/fold-1.safetensors",
                    help="a tactile.mve (or tactile.cnn) fold's safetensors")
    ap.add_argument("--topic", default="/biotac/left")
    args = ap.parse_args(argv)
    for path, what in ((args.session, "session"), (args.models, "models")):
        if not __import__("os").path.exists(path):
            print(f"mfm replay: {what} file {path} not found", file=sys.stderr)
            return 2
    res = replay(args.session, args.models, args.topic)
    return 0 if res["frames"] else 1


if __name__ == "__main__":
    sys.exit(main())
