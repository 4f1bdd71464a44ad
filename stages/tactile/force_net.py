"""The ICRA 2019 BioTac force-estimation network (Sundaralingam et al.), ported to torch.

Three parts, read top to bottom: a reader for TensorFlow 1 checkpoints (the "tensor bundle":
a LevelDB-format sorted table of BundleEntryProto records in the .index file, raw tensor bytes
in the .data file) in plain Python, no TensorFlow; the network with the checkpoint's weights
mapped in; its preprocessing from tared electrode values (the electrode voxel grid, the contact
point estimate and its one-hot grid, the PDC gate). Facts: docs/sources.md, the ICRA 2019
force network.

Tare sign: the network takes raw counts minus the no-contact baseline, as the original code
tares; raw counts fall under compression, so a press gives negative tared values, and the
network's force (like Lin et al.'s normal estimate -sum(e_i n_i)) points out of the pad, toward
the object: it is the force the fingertip applies. Our own pipeline's electrode changes are the
other sign (baseline - raw, the impedance change, positive under compression) and are taken
against the stable grasp, so the benchmark tares the raw counts itself.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from stages.tactile.electrodes import ELECTRODE_NORMALS, ELECTRODE_POS_MM

TABLE_MAGIC = 0xDB4775248B80FB57
DTYPES = {1: np.float32, 2: np.float64, 3: np.int32, 4: np.uint8, 5: np.int16, 6: np.int8,
          9: np.int64, 10: np.bool_, 19: np.float16}


class CheckpointError(Exception):
    """A checkpoint file is missing, truncated, corrupt or not a TensorFlow tensor bundle."""


# -- crc32c (Castagnoli), as TensorFlow checks tensor data ------------------------------------
# Pure Python and table-driven: slow per byte, but read once per stage on a 1 MB checkpoint
# (its cost against the inference: benchmarks/bench_force_net.py, docs/cnn.md).


def _crc32c_table() -> list[int]:
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        table.append(c)
    return table


_CRC_TABLE = _crc32c_table()


def crc32c(data: bytes) -> int:
    crc = 0xFFFFFFFF
    table = _CRC_TABLE
    for b in data:
        crc = table[(crc ^ b) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFF


def unmask_crc(masked: int) -> int:
    """LevelDB/TensorFlow store crc32c masked: rot(crc, 15) + 0xa282ead8."""
    rot = (masked - 0xA282EAD8) & 0xFFFFFFFF
    return ((rot >> 17) | (rot << 15)) & 0xFFFFFFFF


# -- protobuf wire format, just enough for BundleEntryProto -------------------------------------


def _varint(buf: bytes, off: int) -> tuple[int, int]:
    shift = result = 0
    while True:
        if off >= len(buf):
            raise CheckpointError("truncated varint")
        b = buf[off]
        off += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, off
        shift += 7


def _fields(buf: bytes):
    off = 0
    while off < len(buf):
        key, off = _varint(buf, off)
        num, wire = key >> 3, key & 7
        if wire == 0:
            val, off = _varint(buf, off)
        elif wire == 1:
            val, off = struct.unpack_from("<Q", buf, off)[0], off + 8
        elif wire == 2:
            n, off = _varint(buf, off)
            val, off = buf[off: off + n], off + n
        elif wire == 5:
            val, off = struct.unpack_from("<I", buf, off)[0], off + 4
        else:
            raise CheckpointError(f"unsupported protobuf wire type {wire}")
        yield num, val


def _entry(buf: bytes) -> dict:
    e = {"dtype": 0, "shape": [], "shard_id": 0, "offset": 0, "size": 0, "crc32c": None}
    for num, val in _fields(buf):
        if num == 1:
            e["dtype"] = val
        elif num == 2:
            for n2, dim in _fields(val):
                if n2 == 2:
                    e["shape"].append(next((v for k, v in _fields(dim) if k == 1), 0))
        elif num == 3:
            e["shard_id"] = val
        elif num == 4:
            e["offset"] = val
        elif num == 5:
            e["size"] = val
        elif num == 6:
            e["crc32c"] = val
    return e


# -- the LevelDB table of the .index file -------------------------------------------------------


def _block(data: bytes, offset: int, size: int, path: Path) -> bytes:
    if offset + size + 5 > len(data):
        raise CheckpointError(f"{path}: truncated (a block ends past the end of the file)")
    block = data[offset: offset + size]
    kind = data[offset + size]
    (stored,) = struct.unpack_from("<I", data, offset + size + 1)
    if crc32c(block + bytes([kind])) != unmask_crc(stored):
        raise CheckpointError(f"{path}: corrupt (block checksum mismatch at byte {offset})")
    if kind != 0:
        raise CheckpointError(f"{path}: compressed table blocks (type {kind}) are not supported")
    return block


def _block_entries(block: bytes):
    (n_restarts,) = struct.unpack_from("<I", block, len(block) - 4)
    end = len(block) - 4 - 4 * n_restarts
    off, key = 0, b""
    while off < end:
        shared, off = _varint(block, off)
        non_shared, off = _varint(block, off)
        vlen, off = _varint(block, off)
        key = key[:shared] + block[off: off + non_shared]
        off += non_shared
        yield key, block[off: off + vlen]
        off += vlen


def read_index(path: str | Path) -> dict[str, dict]:
    """{variable name: entry (dtype, shape, shard, offset, size, crc32c)} of a .index file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"{path}: not found") from None
    if len(data) < 48:
        raise CheckpointError(f"{path}: too short for a TensorFlow checkpoint index")
    (magic,) = struct.unpack_from("<Q", data, len(data) - 8)
    if magic != TABLE_MAGIC:
        raise CheckpointError(f"{path}: not a TensorFlow checkpoint index (bad table magic)")
    footer = data[len(data) - 48: len(data) - 8]
    _meta_off, o = _varint(footer, 0)
    _meta_size, o = _varint(footer, o)
    idx_off, o = _varint(footer, o)
    idx_size, o = _varint(footer, o)
    entries = {}
    for _key, handle in _block_entries(_block(data, idx_off, idx_size, path)):
        b_off, o = _varint(handle, 0)
        b_size, _ = _varint(handle, o)
        for key, value in _block_entries(_block(data, b_off, b_size, path)):
            if key:  # the empty key holds the BundleHeaderProto
                entries[key.decode()] = _entry(value)
    if not entries:
        raise CheckpointError(f"{path}: holds no tensors")
    return entries


def read_checkpoint(folder: str | Path, prefix: str = "model.ckpt") -> dict[str, np.ndarray]:
    """Every tensor of a single-shard checkpoint, CRC-checked."""
    folder = Path(folder)
    index = read_index(folder / f"{prefix}.index")
    data_path = folder / f"{prefix}.data-00000-of-00001"
    try:
        data = data_path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"{data_path}: not found") from None
    out = {}
    for name, e in index.items():
        if e["shard_id"] != 0:
            raise CheckpointError(f"{name}: sharded checkpoints are not supported")
        if e["dtype"] not in DTYPES:
            continue
        raw = data[e["offset"]: e["offset"] + e["size"]]
        if len(raw) != e["size"]:
            raise CheckpointError(f"{data_path}: truncated (tensor {name} needs bytes "
                                  f"{e['offset']}-{e['offset'] + e['size']}, the file has "
                                  f"{len(data)})")
        if e["crc32c"] is not None and crc32c(raw) != unmask_crc(e["crc32c"]):
            raise CheckpointError(f"{data_path}: corrupt (crc32c mismatch in tensor {name})")
        out[name] = np.frombuffer(raw, dtype=DTYPES[e["dtype"]]).reshape(e["shape"]).copy()
    return out


# -- preprocessing --------------------------------------------------------------------------------

POS_M = ELECTRODE_POS_MM / 1000.0
EDGES = np.histogramdd(POS_M, bins=(15, 15, 7))[1]
GRID = (16, 16, 8)


def voxel_index(points_m: np.ndarray) -> np.ndarray:
    """numpy.digitize(point, edges) - 1 per axis, as the original (a -1 wraps, as there)."""
    p = np.atleast_2d(points_m)
    return np.stack([np.digitize(p[:, a], EDGES[a]) - 1 for a in range(3)], axis=1)


ELECTRODE_VOXELS = voxel_index(POS_M)


def contact_point(tared: np.ndarray) -> np.ndarray:
    """Lin et al. (docs/sources.md, BioTac 4): sum(e^2 p) / sum(e^2), projected to a 5.5 mm
    radius (the whole vector on the tip, x > 0; only (y, z) on the cylinder). (n, 19) -> (n, 3)
    metres."""
    e2 = np.asarray(tared, dtype=np.float64) ** 2
    c = e2 @ POS_M / np.maximum(e2.sum(axis=1, keepdims=True), 1e-30)
    r = 0.0055
    tip = c[:, 0] > 0
    out = c.copy()
    norm = np.linalg.norm(c, axis=1, keepdims=True)
    out[tip] = c[tip] / np.maximum(norm[tip], 1e-12) * r
    yz = np.linalg.norm(c[~tip, 1:], axis=1, keepdims=True)
    out[~tip, 1:] = c[~tip, 1:] / np.maximum(yz, 1e-12) * r
    return out


def voxelise(tared: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(electrode grid, contact-point one-hot grid), each (n, 16, 16, 8) float32."""
    tared = np.atleast_2d(np.asarray(tared, dtype=np.float32))
    n = len(tared)
    el = np.zeros((n, *GRID), np.float32)
    i, j, k = ELECTRODE_VOXELS.T
    el[:, i, j, k] = tared
    cp = np.zeros((n, *GRID), np.float32)
    v = voxel_index(contact_point(tared))
    cp[np.arange(n), v[:, 0], v[:, 1], v[:, 2]] = 1.0
    return el, cp


def normal_direction(tared: np.ndarray) -> np.ndarray:
    """-sum(e_i n_i), normalised (docs/sources.md, BioTac 4)."""
    d = -np.asarray(tared, dtype=np.float64) @ ELECTRODE_NORMALS
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


# -- projection into the object's contact plane --------------------------------------------------


def in_plane_angle(force_bt: np.ndarray, contact_angle: float) -> np.ndarray:
    """The direction of a force (BioTac frame) within the contact plane, in the object's
    force/torque-sensor convention (x distal along the face, y lateral; radians in [0, 2 pi)).

    With the finger axis at ``contact_angle`` to the face, the plane is spanned by the distal
    direction (cos a, 0, sin a) and the lateral axis (0, 1, 0) of the sensor frame, and the
    contact normal is (sin a, 0, -cos a) (stages/tactile/sim/biotac.py). This is the direction of
    the force itself; the network's force is the one the fingertip applies to the object, so
    it points along the gripper's motion and the label (the object against a fixed gripper) is
    this angle plus 180 degrees."""
    f = np.atleast_2d(force_bt)
    distal = np.array([np.cos(contact_angle), 0.0, np.sin(contact_angle)])
    lateral = np.array([0.0, 1.0, 0.0])
    return np.mod(np.arctan2(f @ lateral, f @ distal), 2 * np.pi)


# -- the network ----------------------------------------------------------------------------------


# The grid's axes split into the bits the four stride-2 layers consume: i (16) = i3 i2 i1 i0,
# j (16) = j3 j2 j1 j0, k (8) = k2 k1 k0. Ordered (i3 j3)(i2 j2 k2)(i1 j1 k1)(i0 j0 k0), the
# 2 x 2 x 2 patches of the first layer are the innermost 8 voxels, those of the next layer the
# next 8 cells, and so on: every layer's input is already a (cells, patch x channels) matrix.
_BLOCKED = (0, 1, 5, 2, 6, 9, 3, 7, 10, 4, 8, 11)


def _blocked_order():
    """The grid's 2,048 voxels' flat indices in _BLOCKED order (what ``_blocked`` gathers)."""
    import torch

    return torch.arange(2048).reshape((2,) * 11).permute([a - 1 for a in _BLOCKED[1:]]
                                                         ).reshape(-1)


def _blocked(grid, order):
    """(n, 16, 16, 8) grids -> (n x 256 cells, 8 voxels of a patch): one gather by ``order``
    (``_blocked_order()``; the same values as
    ``grid.reshape(n, *(2,) * 11).permute(_BLOCKED)``, whose strided copy took ~30x longer)."""
    import torch

    n = len(grid)
    return torch.index_select(grid.reshape(n, 2048), 1, order.to(grid.device)).reshape(n * 256, 8)


def build_model(weights: dict[str, np.ndarray]):
    """The torch port with the checkpoint's weights, kept in the checkpoint's TF layouts.

    Every convolution has kernel 2 and stride 2, so its patches do not overlap: with the input
    grid reordered once into nested 2 x 2 x 2 blocks (``_BLOCKED``), each layer is one matrix
    product of (cells, 8 x channels) with the kernel reshaped to (8 x in, out), whose row order
    [k1, k2, k3, in] is the TF kernel's own. No convolution and no reshuffle of activations
    remain (a 3-D convolution on CPU was most of a training step). The merge of the two
    branches needs no concatenation either: Conv_2's kernel splits into the rows of each branch.
    Same function as the TensorFlow graph (the reference vectors,
    tests/tactile/test_force_net.py). Every product runs through stages.tactile.cnn.addmm
    (oneDNN's, forward and backward, in float32 on the CPU)."""
    import torch
    from torch import nn

    from stages.tactile.cnn import addmm

    F = torch.nn.functional

    def param(a: np.ndarray) -> nn.Parameter:
        return nn.Parameter(torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32)))

    class Layer(nn.Module):
        """A conv or dense layer, kernel [k1, k2, (k3,) in, out] or [in, out] as in TF."""

        def __init__(self, name: str):
            super().__init__()
            self.name = name
            self.weight = param(weights[f"{name}/weights"])
            self.bias = param(weights[f"{name}/biases"])

        def forward(self, x, rows: slice | None = None, add=None):
            """x @ kernel + bias; ``rows``: x holds only these input channels; ``add``: a
            partial product of the other channels, added instead of the bias."""
            w = self.weight if rows is None else self.weight[..., rows, :]
            return addmm(self.bias if add is None else add, x, w.reshape(x.shape[-1], -1))

    class LayerNorm(nn.Module):
        """tf.contrib.layers.layer_norm: normalise each sample over all its values, then
        scale and shift per channel (the last axis), epsilon 1e-12."""

        def __init__(self, i: int):
            super().__init__()
            self.name = "LayerNorm" if i == 0 else f"LayerNorm_{i}"
            self.gamma = param(weights[f"{self.name}/gamma"])
            self.beta = param(weights[f"{self.name}/beta"])

        def forward(self, x):  # (n, cells, channels) or (n, channels)
            shape = x.shape[1:]
            return torch.relu_(F.layer_norm(x, shape, self.gamma.expand(shape),
                                            self.beta.expand(shape), eps=1e-12))

    order = _blocked_order()

    class ForceNet(nn.Module):
        def __init__(self):
            super().__init__()
            self.layers = nn.ModuleList(Layer(n) for n in (
                "Conv", "Conv_1", "Conv_2", "Conv_3", "Conv_4", "fully_connected",
                "fully_connected_1", "fully_connected_2"))
            self.norms = nn.ModuleList(LayerNorm(i) for i in range(7))

        def tf_variables(self) -> dict:
            """The parameters under the checkpoint's variable names and layouts."""
            out = {f"{m.name}/weights": m.weight for m in self.layers}
            out.update({f"{m.name}/biases": m.bias for m in self.layers})
            out.update({f"{m.name}/gamma": m.gamma for m in self.norms})
            out.update({f"{m.name}/beta": m.beta for m in self.norms})
            return out

        def forward(self, electrodes, contact):
            """(n, 16, 16, 8) grids -> (n, 3) force in newtons, BioTac frame."""
            n = len(electrodes)
            conv_a, conv_b, conv2, conv3, conv4, fc1, fc2, fc3 = self.layers
            ln_a, ln_b, ln2, ln3, ln4, ln5, ln6 = self.norms

            a = ln_a(conv_a(_blocked(electrodes, order)).view(n, 256, -1))  # (n, 8x8x4, 64)
            b = ln_b(conv_b(_blocked(contact, order)).view(n, 256, -1))
            ca = a.shape[-1]
            x = conv2(b.reshape(n * 32, -1), slice(ca, None),        # merge: Conv_2 on A ++ B
                      conv2(a.reshape(n * 32, -1), slice(0, ca)))
            x = ln2(x.view(n, 32, -1))                                # (n, 4 x 4 x 2, 64)
            x = ln3(conv3(x.reshape(n * 4, -1)).view(n, 4, -1))       # (n, 2 x 2 x 1, 64)
            x = ln4(conv4(x.reshape(n, -1)))                          # (n, 128)
            x = ln6(fc2(ln5(fc1(x))))
            return fc3(x)

    return ForceNet().eval()


def estimate_forces(model, tared: np.ndarray, pdc_tared: np.ndarray | None = None,
                    pdc_gate: float = 10.0, batch: int = 4096) -> np.ndarray:
    """(n, 19) tared electrodes -> (n, 3) forces; zero where the tared PDC is at most the gate
    (the original inference code's rule), when PDC is given."""
    import torch

    from stages.tactile.images import check_electrodes

    tared = check_electrodes(tared, "estimate_forces: tared electrodes")
    if tared.ndim != 2:
        raise ValueError(f"estimate_forces: tared electrodes: expected shape (n, 19), got "
                         f"{tared.shape}")
    if pdc_tared is not None:
        pdc_tared = np.asarray(pdc_tared)
        if pdc_tared.shape != (len(tared),):
            raise ValueError(f"estimate_forces: pdc_tared: expected shape ({len(tared)},), one "
                             f"value per frame, got {pdc_tared.shape}")
        if np.issubdtype(pdc_tared.dtype, np.inexact) and not np.isfinite(pdc_tared).all():
            raise ValueError("estimate_forces: pdc_tared holds NaN or infinite values")
    out = []
    with torch.no_grad():
        for i in range(0, len(tared), batch):
            el, cp = voxelise(tared[i: i + batch])
            out.append(model(torch.from_numpy(el), torch.from_numpy(cp)).numpy())
    f = np.concatenate(out) if out else np.zeros((0, 3), np.float32)
    if pdc_tared is not None:
        f[np.asarray(pdc_tared) <= pdc_gate] = 0.0
    return f
