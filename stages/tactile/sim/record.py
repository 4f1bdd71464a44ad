"""The tactile logging stage: simulate every trial of a protocol and write one MCAP per session.

``tactile.record@ch2`` and ``tactile.record@ch3`` are recording stages: they write
data_raw/tactile/<protocol>/session-NN.mcap only when that folder is empty, and never overwrite
it (the engine's rule). With ``tactile.record.source = "files"`` nothing is simulated: the stage
refuses to invent data and says where a lab's own logs go.

Layout of a session file (docs/raw-logs.md): /biotac/left and /biotac/right (mfm_msgs/msg/BioTac,
100 Hz), /object/wrench (geometry_msgs/msg/WrenchStamped, the Nano17 under the left digit's
face), /wam/joint_states (sensor_msgs/msg/JointState), /trial/events (mfm_msgs/msg/TrialEvent),
and a "session" metadata record.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time

import numpy as np

from pipeline import MFMError, stage
from stages.logs.recording import package_version, start_ns

TOPICS = {
    "/biotac/left": "mfm_msgs/msg/BioTac",
    "/biotac/right": "mfm_msgs/msg/BioTac",
    "/object/wrench": "geometry_msgs/msg/WrenchStamped",
    "/wam/joint_states": "sensor_msgs/msg/JointState",
    "/trial/events": "mfm_msgs/msg/TrialEvent",
}
SENSOR_FRAMES = ("left", "right")
FT_FRAME = "ft_sensor"
MODEL_VERSION = "mfm-biotac-1"
#: the BioTac model's non-idealities a recording takes from [tactile.sensor]
SENSOR_KEYS = ("drift_counts", "pressure_coupling_counts_per_n")
_TESTBEDS: dict = {}


def _testbed(cfg_fields: dict):
    """One testbed per worker process and configuration (built once, restored per trial)."""
    from stages.tactile.sim.skin import SkinParams
    from stages.tactile.sim.testbed import Testbed, TestbedConfig

    key = repr(sorted(cfg_fields.items()))
    if key not in _TESTBEDS:
        fields = dict(cfg_fields)
        fields["skin"] = SkinParams(**fields["skin"])
        _TESTBEDS[key] = Testbed(TestbedConfig(**fields))
    return _TESTBEDS[key]


def record_trial(job: dict) -> dict:
    """Simulate one trial and encode its messages (runs in a worker process)."""
    tb = _testbed(job["cfg"])
    spec = job["spec"]
    t_start = time.perf_counter()
    log = tb.run_trial(spec, job["sensors"], job["ft_bias"], job.get("sensor_params"))
    wall = time.perf_counter() - t_start
    return {"messages": encode_trial(log, spec, job["t0_ns"]), "diagnostics": log.diagnostics,
            "duration": log.duration, "wall": wall, "trial_id": spec.trial_id}


def encode_trial(log, spec, t0_ns: int) -> list[tuple[str, int, bytes]]:
    """A trial's messages, (topic, log time, CDR bytes), in time order (ties: TOPICS' order).

    Each topic's messages are encoded at once (cdr.*_many: 2.5 ms for a paper ch3 trial's
    3,806 messages against 33.5 ms a message at a time, AMD EPYC,
    benchmarks/bench_record_encode.py), then merged: the same bytes."""
    from stages.logs import cdr
    from stages.robot.wam import JOINT_NAMES

    def ns(t) -> np.ndarray:    # t0 + int(round(t * 1e9)) of each time: both round half to even
        return t0_ns + np.rint(np.asarray(t, float) * 1e9).astype(np.int64)

    bt_ns = ns(log.biotac_t)
    streams = [(f"/biotac/{frame}", bt_ns, cdr.biotac_many(
        bt_ns, frame, log.pdc[i], log.tdc[i], log.tac[i], log.pac[i], log.electrodes[i]))
        for i, frame in enumerate(SENSOR_FRAMES)]
    w_ns = ns(log.wrench_t)
    streams.append(("/object/wrench", w_ns, cdr.wrench_stamped_many(w_ns, FT_FRAME, log.wrench)))
    names = [*JOINT_NAMES, "finger_left_slide", "finger_right_slide"]
    j_ns = ns(log.joint_t)
    streams.append(("/wam/joint_states", j_ns, cdr.joint_state_many(
        j_ns, "wam_base", names, log.joint_q, log.joint_qd, log.joint_tau)))
    e_ns = ns([t for _, t in log.events])
    streams.append(("/trial/events", e_ns, [cdr.trial_event(
        int(stamp), FT_FRAME, name, spec.trial_id, spec.session, spec.replicate, spec.angle,
        spec.speed, spec.distance, spec.grip_level, spec.grip_force)
        for (name, _), stamp in zip(log.events, e_ns, strict=True)]))
    order = list(TOPICS)
    topics = [topic for topic, st, _ in streams for _ in range(len(st))]
    data = [d for *_, msgs in streams for d in msgs]
    stamps = np.concatenate([st for _, st, _ in streams])
    rank = np.concatenate([np.full(len(st), order.index(topic)) for topic, st, _ in streams])
    sort = np.lexsort((rank, stamps)).tolist()     # stable: a topic's ties keep their order
    stamps_list = stamps.tolist()
    return [(topics[j], stamps_list[j], data[j]) for j in sort]


def _session_start_ns(start_iso: str, session: int) -> int:
    return start_ns(start_iso, session * 86_400)        # session k: + k days


@stage("tactile.record", foreach=["ch2", "ch3"], recording=True,
       params=["tactile.protocol.{item}", "tactile.sim", "tactile.sensor", "tactile.record",
               "wam"],
       outputs=["tactile/{item}/"])
def record(ctx) -> None:
    """Simulate the protocol's trials on the tactile testbed; one MCAP per session."""
    import pybullet  # noqa: F401 - fail early, before any work, if it is missing

    from stages.logs.mcap_io import RawLogWriter
    from stages.tactile.sim.biotac import SensorInstance
    from stages.tactile.sim.protocol import Protocol
    from stages.tactile.sim.skin import SkinParams
    from stages.tactile.sim.testbed import TestbedConfig, trial_duration

    P = ctx.item
    rec = ctx.params.table("tactile.record")
    ctx.simulate_missing("tactile.record.source", f"data_raw/tactile/{P}/",
                         "the session MCAP files (docs/raw-logs.md)")
    protocol = Protocol.from_params(P, ctx.params.table(f"tactile.protocol.{P}"))
    sim = ctx.params.table("tactile.sim")
    cfg = TestbedConfig(
        contact_angle_deg=protocol.contact_angle_deg,
        physics_hz=int(sim["physics_hz"]),
        joint_kp=tuple(ctx.params["wam.joint_kp"]), joint_kd=tuple(ctx.params["wam.joint_kd"]),
        wrench_hz=int(rec["wrench_hz"]), joint_hz=int(rec["joint_hz"]),
        skin=SkinParams(stiffness=sim["skin_stiffness"], damping=sim["skin_damping"],
                        mu_static=sim["mu_static"], mu_kinetic=sim["mu_kinetic"]),
        skin_normal_stiffness=sim["skin_normal_stiffness"],
        contact_scatter_mm=ctx.params["tactile.sensor.contact_scatter_mm"],
    )
    cfg_fields = dataclasses.asdict(cfg)
    sensor_params, nonideal = sensor_model(ctx)
    sensors_rng = ctx.rng(f"{P}-sensors").numpy
    sensors = (SensorInstance.draw(sensors_rng), SensorInstance.draw(sensors_rng))
    folder = ctx.out / "tactile" / P
    folder.mkdir(parents=True)
    errors, slips, shear, grips, walls = [], [], [], [], []
    robot_s = 0.0
    t_all = time.perf_counter()
    for s in range(protocol.sessions):
        srng = ctx.rng(f"{P}-session-{s}").numpy
        session_sensors = tuple(x.for_session(srng) for x in sensors)
        ft_bias = np.concatenate([srng.normal(0.0, 0.05, 3), srng.normal(0.0, 0.002, 3)])
        trials = protocol.session_trials(s, srng)
        t_ns = _session_start_ns(rec["start_time"], s) + 1_000_000_000
        starts = []
        for spec in trials:
            starts.append(t_ns)
            t_ns += int(round((trial_duration(cfg, spec) + rec["reset_s"]) * 1e9))
        rests = _rest_offsets(sensor_params, ctx.rng(f"{P}-session-{s}-drift").numpy,
                              len(trials) + 1, len(sensors))
        jobs = []
        for i, (spec, t0) in enumerate(zip(trials, starts, strict=True)):
            trial_sensors = (session_sensors if rests is None else tuple(
                dataclasses.replace(x, rest_offset=rests[j][i], rest_after=rests[j][i + 1])
                for j, x in enumerate(session_sensors)))
            jobs.append({"cfg": cfg_fields, "spec": spec, "sensors": trial_sensors,
                         "ft_bias": ft_bias, "t0_ns": t0, "sensor_params": sensor_params})
        robot_s += (t_ns - jobs[0]["t0_ns"]) / 1e9
        path = folder / f"session-{s + 1:02d}.mcap"
        with open(path, "wb") as f:
            w = RawLogWriter(f, TOPICS)
            w.metadata("session", {
                "protocol": P, "session": s + 1, "trials": len(trials),
                "seed": ctx.seed(f"{P}-session-{s}"), "source": "simulation",
                "simulator": f"pybullet {package_version('pybullet')}",
                "biotac_model": MODEL_VERSION, **nonideal,
                "contact_angle_deg": protocol.contact_angle_deg,
                "ft_sensor": "simulated Nano17 under the left digit's face",
                "wrench_rate_hz": rec["wrench_hz"], "joint_rate_hz": rec["joint_hz"],
            })
            for res in ctx.imap(record_trial, jobs, desc=f"tactile.record@{P} session {s + 1}"):
                w.write_many(res["messages"])
                d = res["diagnostics"]
                errors.append(d["angle_error"])
                slips.append(d["slip_fraction"])
                shear.append(d["shear_change"])
                grips.append(-d["grip_force_measured"])
                walls.append(res["wall"])
            w.finish()
        ctx.log.info("session %d: %d trials -> %s", s + 1, len(trials), path.name)
    err_deg = np.degrees(np.array(errors))
    total_mb = sum(p.stat().st_size for p in folder.glob("*.mcap")) / 1e6
    n = len(errors)
    ctx.metrics({
        "trials": n,
        "sessions": protocol.sessions,
        "angle_error_deg_mean": float(err_deg.mean()),
        "angle_error_deg_std": float(err_deg.std()),
        "angle_error_deg_abs_p95": float(np.percentile(np.abs(err_deg), 95)),
        "angle_error_deg_abs_max": float(np.abs(err_deg).max()),
        "shear_change_n_mean": float(np.mean(shear)),
        "grip_force_n_min": float(np.min(grips)),
        "grip_force_n_max": float(np.max(grips)),
        "slip_fraction_mean": float(np.mean(slips)),
        "sim_seconds_per_trial": float(np.mean(walls)),
        "wall_seconds": time.perf_counter() - t_all,
        "robot_seconds": robot_s,
        "mb_per_trial": total_mb / n,
        "megabytes": total_mb,
        "cartesian_stiffness_eig_n_per_m": _stiffness_eigs(cfg),
    })
    if not math.isfinite(float(err_deg.std())):
        raise MFMError(f"tactile.record@{P}: non-finite diagnostics")


def sensor_model(ctx):
    """The BioTac model's constants with the non-idealities of [tactile.sensor], and what the
    recording's metadata says of them: nothing when they are all off (the ideal model's logs
    stay what they were), else the whole table."""
    from stages.tactile.sim.biotac import BioTacParams

    t = {k: ctx.params[f"tactile.sensor.{k}"] for k in SENSOR_KEYS}
    params = BioTacParams(**t)
    on = params.drift_counts > 0.0 or params.pressure_coupling_counts_per_n != 0.0
    return params, ({"biotac_nonidealities": json.dumps(t, sort_keys=True)} if on else {})


def _rest_offsets(params, rng: np.random.Generator, n: int,
                  n_sensors: int) -> list[np.ndarray] | None:
    """Each sensor's rest-level offsets (counts, (n, 19)) along a session: row i is where trial
    i starts and row i + 1 where its release puts the level (a fresh N(0, drift_counts^2) per
    electrode, as the model draws at a release), so each trial starts where the previous one's
    release left it; row 0, the session's start, is the pristine baseline. None when off."""
    from stages.tactile.sim.biotac import N_ELECTRODES

    if params.drift_counts <= 0.0:
        return None
    out = []
    for _ in range(n_sensors):
        x = rng.normal(0.0, params.drift_counts, (n, N_ELECTRODES))
        x[0] = 0.0
        out.append(x)
    return out


def _stiffness_eigs(cfg) -> list[float]:
    from stages.tactile.sim.testbed import Testbed

    tb = Testbed(cfg)
    return [round(float(v), 1) for v in np.linalg.eigvalsh(tb.cartesian_stiffness)]
