"""The streaming estimator: gated by fingerpad motion, context rule, replay of a session."""

import numpy as np
from conftest import require

torch = require("torch")


def nets(tmp_path):
    from safetensors.numpy import save_file

    from stages.tactile.cnn import TactileCNN

    torch.manual_seed(0)
    mean, var = TactileCNN(), TactileCNN(head="variance")
    state = {f"mean.{k}": v.numpy() for k, v in mean.state_dict().items()}
    state |= {f"var.{k}": v.numpy() for k, v in var.state_dict().items()}
    path = tmp_path / "fold-1.safetensors"
    save_file(state, str(path))
    return path


def test_gate_and_context_rule(tmp_path):
    from stages.tactile.realtime import DirectionEstimator, load_models

    mean, var = load_models(str(nets(tmp_path)))
    est = DirectionEstimator(mean, var, baseline_frames=20, target_deg=0.0,
                             tolerance_deg=180.0)
    rng = np.random.default_rng(0)
    rest = 2500 + rng.normal(0, 5, (60, 19))
    out = [est.update(k, e) for k, e in enumerate(rest)]
    assert not any(r.active for r in out)  # noise alone never opens the gate
    ramp = rest[-1] + np.linspace(0, 400, 20)[:, None] * rng.uniform(-1, 1, 19)
    out = [est.update(100 + k, e) for k, e in enumerate(ramp)]
    assert out[-1].active and out[-1].angle_deg is not None and out[-1].act
    # the streamed angle is the torch model's on scipy's Clough-Tocher image of the change from
    # the baseline (the estimator's own image maker and fast network are not the reference)
    from scipy.interpolate import CloughTocher2DInterpolator

    from stages.tactile.images import LAYOUT_XY, pixel_centres

    change = rest[:20].mean(axis=0) - ramp[-1]      # baseline: the first 20 frames
    gx, gy = pixel_centres()
    image = CloughTocher2DInterpolator(LAYOUT_XY, change, fill_value=0.0, tol=1e-12,
                                       maxiter=10_000)(gx.ravel(), gy.ravel()).reshape(20, 20)
    with torch.no_grad():
        s, c = mean(torch.from_numpy(image[None, None].astype(np.float32)))[0].tolist()
    expected = np.degrees(np.arctan2(s, c)) % 360
    assert abs((out[-1].angle_deg - expected + 180) % 360 - 180) < 1e-3
    assert out[-1].uncertainty_deg > 0


def test_replay_of_a_recorded_session(tiny_ch3, tmp_path):
    from stages.logs.reader import decode_generic, scan_mcap
    from stages.tactile.realtime import replay

    session = tiny_ch3.root / "data_raw/tactile/ch3/session-01.mcap"
    res = replay(str(session), str(nets(tmp_path)))
    assert res["active_frames"] > 0 and res["latency_ms_median"] > 0  # speed: bench_cnn.py
    scan = scan_mcap(session, {"/trial/events"})
    td = scan.topics["/trial/events"]
    ev = decode_generic(td.schema, scan.schemas[td.schema], td.payloads)
    t = {(e.trial_id, e.event): e.header.stamp.sec * 10**9 + e.header.stamp.nanosec for e in ev}
    trials = {e.trial_id for e in ev}
    stable = [(t[(i, "baseline_start")] + 2_600_000_000, t[(i, "perturbation_start")])
              for i in trials]
    moving = [(t[(i, "perturbation_start")], t[(i, "release")]) for i in trials]
    # the gate stays shut through the stable grasp and opens during every perturbation
    assert not any(a <= x < b for a, b in stable for x in res["active_times_ns"])
    assert all(any(a <= x <= b for x in res["active_times_ns"]) for a, b in moving)


def test_fast_numpy_path_equals_the_torch_model():
    from stages.tactile.cnn import TactileCNN
    from stages.tactile.realtime import FastCNN

    torch.manual_seed(3)
    for head in ("direction", "variance"):
        net = TactileCNN(head=head)
        net.train()
        for _ in range(3):  # give the batch norms non-trivial running statistics
            net(torch.randn(64, 1, 20, 20) * 200)
        net.eval()
        net.scale.fill_(150.0)
        fast = FastCNN(net)
        x = torch.randn(5, 1, 20, 20) * 300
        with torch.no_grad():
            ref = net(x).numpy()
        ours = np.stack([fast(xi) for xi in x.numpy()])
        np.testing.assert_allclose(ours, ref, rtol=2e-4, atol=1e-6)


def test_two_networks_in_lockstep_equal_each_torch_model():
    """The estimator's path: a direction CNN and an MVE network with different input scales
    and batch-norm statistics, through one FastNets, against each torch model alone."""
    from stages.tactile.cnn import TactileCNN
    from stages.tactile.realtime import FastNets

    torch.manual_seed(4)
    nets = []
    for head, scale in (("direction", 150.0), ("variance", 90.0)):
        net = TactileCNN(head=head).train()
        for _ in range(3):
            net(torch.randn(64, 1, 20, 20) * 200)
        net.eval()
        net.scale.fill_(scale)
        nets.append(net)
    fast = FastNets(nets)
    x = torch.randn(4, 1, 20, 20) * 300
    with torch.no_grad():
        refs = [n(x).numpy() for n in nets]
    for i, xi in enumerate(x.numpy()):
        for ours, ref in zip(fast(xi), refs, strict=True):
            np.testing.assert_allclose(ours, ref[i], rtol=2e-4, atol=1e-6)


def test_scalar_uncertainty_equals_eq_3_4_vectorised():
    from stages.tactile.evaluation import uncertainty_deg, z_value
    from stages.tactile.realtime import uncertainty_one

    rng = np.random.default_rng(5)
    theta = rng.uniform(-np.pi, np.pi, 200)
    s, c = np.sin(theta), np.cos(theta)
    vs, vc = rng.uniform(1e-5, 0.3, 200), rng.uniform(1e-5, 0.3, 200)
    for conf in (0.8, 0.9, 0.99):
        ref = uncertainty_deg(s, c, vs, vc, conf)
        ours = [uncertainty_one(*v, z_value(conf)) for v in zip(s, c, vs, vc, strict=True)]
        np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-9)


def test_mfm_replay_command(tiny_ch3, tmp_path):
    session = tiny_ch3.root / "data_raw/tactile/ch3/session-01.mcap"
    r = tiny_ch3.mfm("replay", str(session), "--models", str(nets(tmp_path)))
    assert "latency_ms_median" in r.stdout and "'frames': " in r.stdout
    r = tiny_ch3.mfm("replay", str(session), "--models", "missing.safetensors", check=False)
    assert r.returncode == 2 and "models file missing.safetensors not found" in r.stderr
