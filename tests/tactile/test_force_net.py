"""The ICRA 2019 force network port against the original's reference vectors and checkpoint."""

import shutil

import numpy as np
import pytest
from conftest import CHECKPOINT as REF

needs_ckpt = pytest.mark.usefixtures("checkpoint")  # skips on a bare clone, fails in CI

SHAPES = {  # docs/sources.md, the ICRA 2019 force network
    "Conv/weights": (2, 2, 2, 1, 64), "Conv_1/weights": (2, 2, 2, 1, 64),
    "Conv_2/weights": (2, 2, 2, 128, 64), "Conv_3/weights": (2, 2, 2, 64, 64),
    "Conv_4/weights": (2, 2, 64, 128), "fully_connected/weights": (128, 64),
    "fully_connected_1/weights": (64, 32), "fully_connected_2/weights": (32, 3),
    **{f"LayerNorm{s}/{p}": (n,) for s, n in zip(
        ["", "_1", "_2", "_3", "_4", "_5", "_6"], [64, 64, 64, 64, 128, 64, 32], strict=True)
       for p in ("beta", "gamma")},
}


@pytest.fixture(scope="module")
def weights(checkpoint):
    from stages.tactile.force_net import read_checkpoint

    return read_checkpoint(checkpoint)


@needs_ckpt
def test_reader_returns_every_variable_with_its_shape(weights):
    for name, shape in SHAPES.items():
        assert weights[name].shape == shape and weights[name].dtype == np.float32
    assert all(np.isfinite(v).all() for v in weights.values())


@needs_ckpt
def test_port_reproduces_the_reference_forces(weights):
    from stages.tactile.force_net import (
        ELECTRODE_VOXELS,
        build_model,
        contact_point,
        estimate_forces,
        voxelise,
    )

    ref = np.load(REF / "icra19_reference_vectors.npz")
    np.testing.assert_array_equal(ELECTRODE_VOXELS, ref["electrode_voxel_index"])
    np.testing.assert_allclose(contact_point(ref["electrodes_tared"]), ref["contact_point_m"],
                               rtol=1e-5, atol=1e-9)
    el, cp = voxelise(ref["electrodes_tared"])
    np.testing.assert_array_equal(el, ref["voxel_electrode"])
    np.testing.assert_array_equal(cp, ref["voxel_cpt"])
    force = estimate_forces(build_model(weights), ref["electrodes_tared"])
    scale = np.abs(ref["force_N"]).max()
    assert np.abs(force - ref["force_N"]).max() <= 1e-4 * scale


@needs_ckpt
def test_pdc_gate_zeroes_forces(weights):
    from stages.tactile.force_net import build_model, estimate_forces

    ref = np.load(REF / "icra19_reference_vectors.npz")
    pdc = np.where(np.arange(64) % 2 == 0, 50.0, 5.0)
    f = estimate_forces(build_model(weights), ref["electrodes_tared"], pdc)
    assert (f[1::2] == 0).all() and (np.abs(f[::2]).sum(axis=1) > 0).all()


def copy_ckpt(tmp_path):
    d = tmp_path / "ckpt"
    d.mkdir(parents=True)
    for f in ("model.ckpt.index", "model.ckpt.data-00000-of-00001"):
        shutil.copy(REF / f, d / f)
    return d


@needs_ckpt
def test_truncated_data_file_is_rejected(tmp_path):
    from stages.tactile.force_net import CheckpointError, read_checkpoint

    d = copy_ckpt(tmp_path)
    data = d / "model.ckpt.data-00000-of-00001"
    data.write_bytes(data.read_bytes()[:-1000])
    with pytest.raises(CheckpointError, match=r"data-00000-of-00001: truncated \(tensor "):
        read_checkpoint(d)


@needs_ckpt
def test_corrupted_files_are_rejected(tmp_path):
    from stages.tactile.force_net import CheckpointError, read_checkpoint

    d = copy_ckpt(tmp_path)
    index = d / "model.ckpt.index"
    raw = bytearray(index.read_bytes())
    raw[100] ^= 0x55
    index.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match=r"model.ckpt.index: corrupt \(block checksum"):
        read_checkpoint(d)
    d2 = copy_ckpt(tmp_path / "b")
    data = d2 / "model.ckpt.data-00000-of-00001"
    raw = bytearray(data.read_bytes())
    raw[len(raw) // 2] ^= 0x01
    data.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match=r"corrupt \(crc32c mismatch in tensor "):
        read_checkpoint(d2)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "model.ckpt.index").write_bytes(b"not a checkpoint at all" * 4)
    with pytest.raises(CheckpointError, match="bad table magic"):
        read_checkpoint(foreign)
    with pytest.raises(CheckpointError, match="not found"):
        read_checkpoint(tmp_path / "nowhere")


def test_projection_of_a_known_force():
    import math

    from stages.tactile.force_net import in_plane_angle

    a = math.radians(30)
    distal = np.array([math.cos(a), 0, math.sin(a)])
    lateral = np.array([0.0, 1.0, 0.0])
    normal = np.array([math.sin(a), 0, -math.cos(a)])
    f = 2.0 * distal + 1.0 * lateral + 5.0 * normal  # the normal part must not matter
    assert in_plane_angle(f, a)[0] == pytest.approx(math.atan2(1.0, 2.0))
    f = -1.0 * distal - 1.0 * lateral + 3.0 * normal
    assert in_plane_angle(f, a)[0] == pytest.approx(math.radians(225.0))


def test_retrained_variant_learns_the_simulated_sensor():
    """Not skipped without the checkpoint: the retrained variant needs nothing downloaded."""
    import torch

    from stages.tactile.force_net import build_model, estimate_forces
    from stages.tactile.sim.force_data import export_weights, random_weights, simulate, train

    torch.manual_seed(0)
    data = simulate(1500, np.random.default_rng(0))
    held = simulate(300, np.random.default_rng(1))

    def median_angle(model):
        p = estimate_forces(model, held["tared"])
        cos = (p * held["force"]).sum(1) / np.maximum(
            np.linalg.norm(p, axis=1) * np.linalg.norm(held["force"], axis=1), 1e-12)
        return float(np.degrees(np.median(np.arccos(np.clip(cos, -1, 1)))))

    model = build_model(random_weights(np.random.default_rng(2)))
    before = median_angle(model)
    g = torch.Generator()
    g.manual_seed(0)
    losses = train(model, data, 2, 128, 1e-3, g)
    assert losses[-1] < losses[0] and median_angle(model) < 0.5 * before
    again = build_model(export_weights(model))
    np.testing.assert_array_equal(estimate_forces(again, held["tared"]),
                                  estimate_forces(model, held["tared"]))
    # the labels follow the network's convention: a pure press points out of the pad
    from stages.tactile.sim.biotac import contact_frame

    i = np.argmin(np.linalg.norm(np.cross(data["force"], data["normal"]), axis=1))
    assert data["force"][i] @ data["normal"][i] > 0
    assert np.allclose(data["normal"][i], contact_frame(np.arccos(-data["normal"][i][2]))[0],
                       atol=1e-6)


def test_a_missing_checkpoint_skips_here_and_fails_in_ci(monkeypatch, tmp_path):
    import conftest

    monkeypatch.setattr(conftest, "CHECKPOINT", tmp_path / "nowhere")
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="CI must have it"):
        conftest.require_checkpoint()
    monkeypatch.delenv("CI")
    with pytest.raises(pytest.skip.Exception):
        conftest.require_checkpoint()


def test_the_blocked_gather_is_the_twelve_axis_permute():
    """The grids' nested 2 x 2 x 2 blocks by one gather equal the permute they replace."""
    import torch

    from stages.tactile.force_net import _BLOCKED, _blocked, _blocked_order

    grid = torch.randn(3, 16, 16, 8, generator=torch.Generator().manual_seed(1))
    want = grid.reshape(3, *(2,) * 11).permute(_BLOCKED).reshape(3 * 256, 8)
    assert torch.equal(_blocked(grid, _blocked_order()), want)
