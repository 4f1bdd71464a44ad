"""A simulated force-estimation dataset and the ICRA 2019 network retrained on it.

The original network was trained on real BioTac data (a BioTac pressed and sheared against a
force/torque sensor; docs/sources.md, the ICRA 2019 force network). The "retrained" benchmark
variant trains the same architecture here on our sensor model instead: the fingertip pressed onto
and sheared along an instrumented surface, so the benchmark runs without the download and shows how
much the training data's distribution matters.

Samples: contact angle uniform over the pad (0-60 degrees), contact point jitter, normal force
0.3-10 N, shear up to 0.8 of the normal force in a uniformly random in-plane direction (the
skin's friction limit; the original protocol pressed and pushed in all directions). The label is
the force the fingertip applies to the surface, in the BioTac frame, the network's convention;
inputs are raw counts minus the no-contact baseline, as the original. The loss is the
original's: squared error over the true magnitude, weighted by 2^(10 (1 - angle(surface normal,
force) / pi)), square root of the mean.
"""

from __future__ import annotations

import math

import numpy as np

from stages.tactile.sim.biotac import (
    BioTacParams,
    SensorInstance,
    contact_frame,
    electrode_deformation,
    impedance_change,
)

WEIGHT_SHAPES = {  # TensorFlow layouts, as in the checkpoint
    "Conv": (2, 2, 2, 1, 64), "Conv_1": (2, 2, 2, 1, 64), "Conv_2": (2, 2, 2, 128, 64),
    "Conv_3": (2, 2, 2, 64, 64), "Conv_4": (2, 2, 64, 128), "fully_connected": (128, 64),
    "fully_connected_1": (64, 32), "fully_connected_2": (32, 3),
}
LN_SIZES = [64, 64, 64, 64, 128, 64, 32]


def simulate(n: int, rng: np.random.Generator, skin_stiffness: float = 1500.0,
             params: BioTacParams | None = None) -> dict[str, np.ndarray]:
    """tared (n, 19) float32, force (n, 3) N and surface normal (n, 3), BioTac frame."""
    p = params or BioTacParams()
    sensor = SensorInstance.draw(rng)
    angle = rng.uniform(0.0, math.radians(60.0), n)
    normal_f = rng.uniform(0.3, 10.0, n)
    shear = normal_f * rng.uniform(0.0, 0.8, n)
    phi = rng.uniform(0.0, 2 * math.pi, n)
    offsets = rng.normal(0.0, 1.0, (n, 2))
    tared = np.empty((n, 19))
    force = np.empty((n, 3))
    normal = np.empty((n, 3))
    for i in range(n):
        nc, lat, dist = contact_frame(angle[i])
        s_lat, s_dist = shear[i] * math.cos(phi[i]), shear[i] * math.sin(phi[i])
        core_shift = np.array([s_lat, s_dist]) / skin_stiffness  # the skin's spring
        d = electrode_deformation(p, angle[i], normal_f[i], core_shift, offsets[i])
        change = impedance_change(p, d) * sensor.gain
        tared[i] = -change + rng.normal(0.0, p.noise_std, 19)  # raw counts fall
        force[i] = normal_f[i] * nc + s_lat * lat + s_dist * dist
        normal[i] = nc
    return {"tared": tared.astype(np.float32), "force": force.astype(np.float32),
            "normal": normal.astype(np.float32)}


def random_weights(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Glorot-uniform kernels, zero biases, unit LayerNorm: a fresh network in TF layout."""
    w: dict[str, np.ndarray] = {}
    for name, shape in WEIGHT_SHAPES.items():
        fan_in = int(np.prod(shape[:-1]))
        fan_out = int(np.prod(shape[:-2])) * shape[-1] if len(shape) > 2 else shape[-1]
        lim = math.sqrt(6.0 / (fan_in + fan_out))
        w[f"{name}/weights"] = rng.uniform(-lim, lim, shape).astype(np.float32)
        w[f"{name}/biases"] = np.zeros(shape[-1], np.float32)
    for i, size in enumerate(LN_SIZES):
        name = "LayerNorm" if i == 0 else f"LayerNorm_{i}"
        w[f"{name}/gamma"] = np.ones(size, np.float32)
        w[f"{name}/beta"] = np.zeros(size, np.float32)
    return w


def weighted_loss(pred, force, normal):
    """The original's loss (facts file): sqrt(mean(w |pred - f|^2 / |f|))."""
    import torch

    mag = torch.linalg.norm(force, dim=1).clamp_min(1e-6)
    cos = (force * normal).sum(dim=1) / mag
    ang = torch.arccos(cos.clamp(-1.0, 1.0))
    w = torch.pow(2.0, 10.0 * (1.0 - ang / math.pi))
    return torch.sqrt((w * ((pred - force) ** 2).sum(dim=1) / mag).mean())


def train(model, data: dict[str, np.ndarray], epochs: int, batch: int, lr: float,
          generator, precision: str = "fp32") -> list[float]:
    """Adam on the weighted loss over shuffled batches; returns the loss per epoch.
    ``precision`` "bf16" runs the forward pass under bf16 autocast (stages.tactile.cnn)."""
    import torch

    from stages.tactile.cnn import autocast
    from stages.tactile.force_net import voxelise

    el, cp = voxelise(data["tared"])
    el, cp = torch.from_numpy(el), torch.from_numpy(cp)
    f, nrm = torch.from_numpy(data["force"]), torch.from_numpy(data["normal"])
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    losses = []
    model.train()
    for _ in range(epochs):
        order = torch.randperm(len(f), generator=generator)
        total = 0.0
        for i in range(0, len(f), batch):
            idx = order[i: i + batch]
            with autocast(precision):
                out = model(el[idx], cp[idx])
            loss = weighted_loss(out.float(), f[idx], nrm[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        losses.append(total / len(f))
    model.eval()
    return losses


def export_weights(model) -> dict[str, np.ndarray]:
    """The trained model's weights in the checkpoint's TF layout (for build_model)."""
    return {k: v.detach().numpy().copy() for k, v in model.tf_variables().items()}
