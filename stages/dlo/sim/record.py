"""The DLO logging stage: run the Chapter 4 tasks on the DLO testbed, one MCAP per run.

``dlo.record@post`` (4.5.1): FT and FVT, each with the fishing line and the rope, around the
post; for each DLO the FT loop's ultimate gain is first probed on the testbed (Ziegler-Nichols)
and both controllers then run with gains derived from it (docs/dlo.md says how).
``dlo.record@cleat`` (4.5.2): the
synthetic human demonstration (its own log) and the four-phase figure-eight with FVT and the
rope. A recording stage: data_raw/dlo/<task>/ is written only when empty, never overwritten.

Topics (docs/raw-logs.md): /dlo/control (mfm_msgs/msg/TensionControl, 500 Hz), /wam/wrench
(geometry_msgs/msg/WrenchStamped, the wrist sensor, 500 Hz), /wam/joint_states
(sensor_msgs/msg/JointState, 500 Hz), /dlo/phase (mfm_msgs/msg/PhaseEvent); the demonstration
log has /demo/pose (geometry_msgs/msg/PoseStamped). A metadata record ``run`` holds the task,
controller, DLO, gains and their tuning, geometry and simulator versions.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from pipeline import MFMError, stage
from stages.logs.recording import package_version, start_ns

TOPICS = {
    "/dlo/control": "mfm_msgs/msg/TensionControl",
    "/wam/wrench": "geometry_msgs/msg/WrenchStamped",
    "/wam/joint_states": "sensor_msgs/msg/JointState",
    "/dlo/phase": "mfm_msgs/msg/PhaseEvent",
    "/sim/dlo/shape": "geometry_msgs/msg/PoseArray",
}
DEMO_TOPICS = {"/demo/pose": "geometry_msgs/msg/PoseStamped"}
TASK_FRAME = "task"
SENSOR_FRAME = "wrist_ft"


def robot_config(table: dict):
    from stages.dlo.sim.testbed import RobotConfig

    t = dict(table)
    t["joint_kp"] = tuple(t["joint_kp"])
    t["joint_kd"] = tuple(t["joint_kd"])
    return RobotConfig(**t)


def dlo_from(params, name: str):
    from stages.dlo.sim.testbed import DLO

    return DLO.from_params(name, params.table(f"dlo.{name}"))


def _start_ns(start_iso: str, index: int) -> int:
    return start_ns(start_iso, 600 * index)             # run k: + 10 min


def encode_run(log, t0_ns: int) -> list[tuple[str, int, bytes]]:
    """The run's messages in time order: (topic, log time, CDR payload)."""
    from stages.logs import cdr
    from stages.robot.wam import JOINT_NAMES

    out = []
    names = list(JOINT_NAMES)
    for row, w, (q, qd, tau) in zip(log.rows, log.wrench, log.joints, strict=True):
        stamp = t0_ns + int(round(row[0] * 1e9))
        out.append(("/dlo/control", stamp, cdr.tension_control(
            stamp, TASK_FRAME, row[1], row[2], [float(x) for x in row[3:]])))
        out.append(("/wam/wrench", stamp, cdr.wrench_stamped(stamp, SENSOR_FRAME, w)))
        out.append(("/wam/joint_states", stamp, cdr.joint_state(
            stamp, "wam_base", names, q, qd, tau)))
    for t, phase, event in log.events:
        stamp = t0_ns + int(round(t * 1e9))
        out.append(("/dlo/phase", stamp, cdr.phase_event(stamp, TASK_FRAME, phase, event)))
    for t, pts in log.shapes:
        stamp = t0_ns + int(round(t * 1e9))
        out.append(("/sim/dlo/shape", stamp, cdr.pose_array(stamp, "world", pts.tolist())))
    order = {"/dlo/phase": 0, "/dlo/control": 1, "/wam/wrench": 2, "/wam/joint_states": 3,
             "/sim/dlo/shape": 4}
    out.sort(key=lambda m: (m[1], order[m[0]]))
    return out


def post_runs(job: dict) -> list[dict]:
    """One DLO around the post (a worker): Ziegler-Nichols probes of the FT loop, then the FT
    and FVT runs with the tuned gains.

    The FVT controller's speed is always |x*| (eq. 4.7), so its force loop saturates by design
    and has no ultimate gain of its own; linearised about u_f = 0 (x_hat* normal to f_hat) it
    moves along f_hat at x* u_f, i.e. it is the FT loop with gain x* k_P. Its ZN gains are
    therefore the FT loop's divided by x*."""
    from stages.dlo.sim.tasks import PostGeometry, run_post
    from stages.dlo.sim.testbed import DLO

    dlo = DLO(**job["dlo"])
    robot = robot_config(job["robot"])
    post, tune = job["post"], job["tuning"]
    geo = PostGeometry(post["f_star"], math.radians(post["omega_deg"]), post["speed"],
                       post["free_length"])
    scene = post_scene(post)
    zn, t_tune = tuned_gains(dlo, robot, post, tune, job["seed"])
    out = []
    for ctl in post["controllers"]:
        scale = 1.0 if ctl == "FT" else 1.0 / post["speed"]
        kp = tune["kp_factor"] * zn["zn_kp"] * scale
        kd = tune["kd_factor"] * zn["zn_kd"] * scale
        tau = derivative_tau(kp, kd, tune["derivative_filter_n"])
        log = run_post(dlo, ctl, kp, kd, geo, post["duration_s"], robot, scene, job["seed"],
                       settle_s=post["settle_s"], derivative_tau=tau)
        info = dict(log.info)
        info.update({"kp": kp, "kd": kd, "derivative_tau_s": tau, "force_tau_s": robot.force_tau,
                     "tuning_wall_s": t_tune,
                     "rtf": post["duration_s"] / info["wall_s"],
                     "gain_scale_from_ft_loop": scale,
                     **{k: v for k, v in zn.items() if k != "probes"}})
        name = f"{ctl.lower()}-{dlo.name}"
        out.append({"messages": encode_run(log, job["t0_ns"][ctl]), "info": info,
                    "probes": zn["probes"], "phases": log.phases, "name": name,
                    "controller": ctl})
    return out


def derivative_tau(kp: float, kd: float, n: float) -> float:
    """The derivative filter's time constant T_d / N (T_d = k_D / k_P; docs/dlo.md); 0 when
    there is no derivative or N is 0 (unfiltered)."""
    return (kd / kp) / n if kd > 0.0 and kp > 0.0 and n > 0.0 else 0.0


def post_scene(post: dict):
    """The post task's scene from ``[dlo.post]``: where the post's root is and how the hand is
    held (docs/dlo.md, "Placement")."""
    from stages.dlo.sim.testbed import Scene

    return Scene(kind="post", post_base=tuple(float(x) for x in post["base"]),
                 hand_pitch_deg=float(post["hand_pitch_deg"]))


def tuned_gains(dlo, robot, post: dict, tune: dict, seed: int) -> tuple[dict, float]:
    """Ziegler-Nichols on the FT loop at the start of the post task (P-only probes)."""
    from stages.dlo.sim.tasks import PostGeometry, post_probe
    from stages.dlo.tuning import ziegler_nichols

    geo = PostGeometry(post["f_star"], math.radians(post["omega_deg"]), post["speed"],
                       post["free_length"])
    t = time.perf_counter()
    # "start": the classical step probe at the task's first configuration; "task": each probe
    # runs the whole post task, judged over every window (the smallest ultimate gain along it)
    whole = tune["probe"] == "task"
    seconds = post["duration_s"] if whole else tune["probe_s"]
    probe = post_probe(dlo, "FT", geo, robot, post_scene(post), seed, seconds)
    # a task-wide probe that has rung ends there: the same verdict, less simulation (the
    # rope's two ringing paper probes rang 13 and 15 s into their 30 s)
    zn = ziegler_nichols(probe, tune["k_lo"], tune["k_hi"], post["f_star"],
                         ratio=tune["ratio"], window_s=tune["window_s"],
                         judge="every" if whole else "last", stop_early=whole)
    return zn, time.perf_counter() - t


def cleat_run(job: dict) -> dict:
    """The figure-eight around the cleat (a worker): the demonstration, then the run."""
    from stages.dlo.sim.cleat_task import demonstration, run_cleat
    from stages.dlo.sim.testbed import DLO, Scene

    dlo = DLO(**job["dlo"])
    robot = robot_config(job["robot"])
    cleat = job["cleat"]
    # FVT linearised about u_f = 0 is the FT loop with gain x* k_P (post_runs), so the gains
    # that give the cleat's loop the FT loop's tuning are the FT gains over the speed the cleat
    # runs at (x* = dlo.cleat.speed), not over the post's x*
    scale = 1.0 / cleat["speed"]
    zn, t_tune, ft_kp, ft_kd = cleat_ft_tuning(job, dlo, robot)
    cleat = dict(cleat, kp=ft_kp * scale, kd=ft_kd * scale)
    cleat["derivative_tau"] = derivative_tau(cleat["kp"], cleat["kd"],
                                             job["tuning"]["derivative_filter_n"])
    scene = Scene(kind="cleat", hand_pitch_deg=float(cleat["hand_pitch_deg"]))
    demo = demonstration(scene, cleat, dlo.sim_radius, np.random.default_rng(job["seed"]),
                         hz=robot.control_hz)
    log = run_cleat(dlo, robot, scene, cleat, demo, job["seed"])
    info = dict(log.info)
    info.update({"kp": cleat["kp"], "kd": cleat["kd"], "derivative_tau_s":
                 cleat["derivative_tau"], "force_tau_s": robot.force_tau, "tuning_wall_s": t_tune,
                 "tuned_on": ("post ft-rope.mcap" if job["post_tuning"] is not None
                              else "this testbed"),
                 **{k: v for k, v in zn.items() if k != "probes"}})
    info["rtf"] = float(log.rows[-1][0]) / info["wall_s"] if log.rows else math.nan
    return {"messages": encode_run(log, job["t0_ns"]), "info": info, "probes": zn["probes"],
            "phases": log.phases, "demo": demo, "name": "fvt-rope", "controller": "FVT"}


def cleat_ft_tuning(job: dict, dlo, robot) -> tuple[dict, float, float, float]:
    """The FT loop's tuning the cleat's gains come from: (Ziegler-Nichols results and probes,
    seconds spent probing, FT k_P, FT k_D). The post's FT rope run's (``job["post_tuning"]``,
    post_rope_tuning) when there is one; else the FT loop probed here, as the post does."""
    tuned = job["post_tuning"]
    if tuned is not None:
        return tuned["zn"], 0.0, tuned["kp"], tuned["kd"]
    zn, t_tune = tuned_gains(dlo, robot, job["post"], job["tuning"], job["tune_seed"])
    return (zn, t_tune, job["tuning"]["kp_factor"] * zn["zn_kp"],
            job["tuning"]["kd_factor"] * zn["zn_kd"])


def _write_demo(path, demo: dict, t0_ns: int, meta: dict) -> None:
    from stages.logs import cdr
    from stages.logs.mcap_io import RawLogWriter

    topics = {**DEMO_TOPICS, "/dlo/phase": "mfm_msgs/msg/PhaseEvent"}
    with open(path, "wb") as f:
        w = RawLogWriter(f, topics)
        w.metadata("demonstration", meta)
        t_ns = t0_ns
        quat = [0.0, 0.0, 0.0, 1.0]
        for name in sorted(demo):
            seg = demo[name]
            w.write("/dlo/phase", t_ns, cdr.phase_event(t_ns, "world", name, "start"))
            for t, xyz in zip(seg["t"], seg["xyz"], strict=True):
                stamp = t_ns + int(round(t * 1e9))
                w.write("/demo/pose", stamp, cdr.pose_stamped(stamp, "world", xyz.tolist(), quat))
            t_ns += int(round(seg["t"][-1] * 1e9)) + 1_000_000_000
            w.write("/dlo/phase", t_ns - 500_000_000, cdr.phase_event(
                t_ns - 500_000_000, "world", name, "end"))
        w.finish()


@stage("dlo.record", foreach=["post", "cleat"], recording=True,
       # the cleat is tuned on the post's rope: it reads the post's FT rope run (its gains and
       # probes) and the post's table; the post never reads the cleat's, so a cleat param
       # reruns only the cleat
       inputs={"cleat": ["dlo.record@post"]},
       params=["dlo.record", "dlo.robot", "wam", "dlo.fishing_line@post", "dlo.rope", "dlo.post",
               "dlo.cleat@cleat", "dlo.tuning"],
       outputs=["dlo/{item}/"])
def record(ctx) -> None:
    """Run the Chapter 4 task on the DLO testbed and log every run as MCAP."""
    import pybullet  # noqa: F401 - fail early if it is missing


    task = ctx.item
    rec = ctx.params.table("dlo.record")
    ctx.simulate_missing("dlo.record.source", f"data_raw/dlo/{task}/",
                         "the run MCAP files (docs/raw-logs.md)")
    import dataclasses

    robot = {**ctx.params.table("dlo.robot"), **ctx.params.table("wam")}
    spec = ctx.params.table("dlo.post")
    tuning = ctx.params.table("dlo.tuning")
    folder = ctx.out / "dlo" / task
    folder.mkdir(parents=True)
    if task == "cleat":
        _record_cleat(ctx, folder, rec, robot, spec, tuning)
        return
    jobs = []
    for di, name in enumerate(spec["dlos"]):
        jobs.append({"dlo": dataclasses.asdict(dlo_from(ctx.params, name)),
                     "robot": robot, "post": spec, "tuning": tuning,
                     "seed": ctx.seed(f"{task}-{name}"),
                     "t0_ns": {ctl: _start_ns(rec["start_time"], ci * len(spec["dlos"]) + di)
                               for ci, ctl in enumerate(spec["controllers"])}})
    metrics = {}
    t_all = time.perf_counter()
    results = [r for runs in ctx.imap(post_runs, jobs, desc=f"dlo.record@{task}") for r in runs]
    for res in results:
        path = folder / f"{res['name']}.mcap"
        info = res["info"]
        job = next(j for j in jobs if res["name"].endswith("-" + j["dlo"]["name"]))
        write_run(path, {
            "task": task, "controller": res["controller"], "dlo": job["dlo"]["name"],
            "seed": job["seed"], "f_star_n": spec["f_star"], "omega_deg_s": spec["omega_deg"],
            "speed_m_s": spec["speed"], "duration_s": spec["duration_s"],
            "dlo_properties": json.dumps(job["dlo"], sort_keys=True)}, robot, res)
        ctx.log.info("%s: kp %.4g kd %.4g (K_u %.4g, T_u %.3f s), %.1f s simulated in %.1f s "
                     "(real-time factor %.2f), DLO wrapped %.0f deg", res["name"], info["kp"],
                     info["kd"], info["k_u"], info["t_u"], spec["duration_s"], info["wall_s"],
                     info["rtf"], info["wrap_deg"])
        metrics[res["name"]] = {k: info[k] for k in (
            "kp", "kd", "k_u", "t_u", "zn_kp", "zn_kd", "wall_s", "tuning_wall_s", "rtf",
            "wrap_deg", "gain_scale_from_ft_loop")}
    metrics["wall_seconds"] = time.perf_counter() - t_all
    ctx.metrics(metrics)


def _record_cleat(ctx, folder, rec: dict, robot: dict, post: dict, tuning: dict) -> None:
    import dataclasses

    cleat = ctx.params.table("dlo.cleat")
    dlo = dlo_from(ctx.params, "rope")
    t0 = _start_ns(rec["start_time"], 10)
    tuned = post_rope_tuning(ctx.input("dlo.record@post", "dlo/post"))
    if tuned is None:
        ctx.log.info("the post has no FT rope run stating its gains: the cleat's loop is "
                     "tuned on this testbed (dlo.tuning)")
    job = {"dlo": dataclasses.asdict(dlo), "robot": robot, "post": post, "tuning": tuning,
           "cleat": cleat, "seed": ctx.seed("cleat"), "tune_seed": ctx.seed("post-rope"),
           "post_tuning": tuned, "t0_ns": t0 + 1_200_000_000_000}
    (res,) = list(ctx.imap(cleat_run, [job], desc="dlo.record@cleat"))
    _write_demo(folder / "demonstration.mcap", res["demo"], t0, {
        "task": "cleat", "source": "simulation (synthetic hand-guided demonstration)",
        "seed": job["seed"], "rate_hz": robot["control_hz"], "speed_m_s": cleat["demo_speed"],
        "segments": json.dumps(sorted(res["demo"]))})
    info = res["info"]
    write_run(folder / "fvt-rope.mcap", {
        "task": "cleat", "controller": "FVT", "dlo": "rope", "seed": job["seed"],
        "f_star_n": cleat["f_star"], "speed_m_s": cleat["speed"],
        "gammas": json.dumps([cleat["gamma_1"], 1.0, cleat["gamma_3"], cleat["gamma_4"]])},
        robot, res)
    ctx.log.info("cleat: FVT kp %.4g kd %.4g; %.1f s simulated in %.1f s (real-time factor "
                 "%.2f); the rope's passes round the cleat: %s", info["kp"], info["kd"],
                 res["messages"][-1][1] / 1e9 - job["t0_ns"] / 1e9, info["wall_s"], info["rtf"],
                 " ".join(info["cleat_passes"]))
    ctx.metrics({"cleat": {k: info[k] for k in ("kp", "kd", "wall_s", "rtf", "cleat_passes",
                                                "activated_at_s")}})


#: what a post run's 'run' record states of its Ziegler-Nichols tuning (beside kp and kd)
ZN_KEYS = ("k_u", "t_u", "zn_kp", "zn_kd")


def post_rope_tuning(folder: Path) -> dict | None:
    """The FT loop's tuning of the rope on the post, as the post's recording states it: the
    gains its ``ft-rope.mcap`` ran with (``kp``, ``kd`` of its 'run' record) and the
    Ziegler-Nichols results and probes behind them (``k_u``, ``t_u``, ``zn_kp``, ``zn_kd``,
    ``tuning_probes``, where the record has them). None when the post has no FT rope run or
    its record states no gains (a lab's log may not): the cleat is then tuned on the testbed.
    A run whose record is damaged or states a gain that is no finite number >= 0 is an error
    that names the file and the key."""
    from stages.logs.reader import LogError, scan_mcap

    path = Path(folder) / "ft-rope.mcap"
    if not path.is_file():
        return None
    try:
        scan = scan_mcap(path, set())
        damage = scan.damage()
        if damage:
            raise LogError(path, damage)
    except LogError as e:
        raise MFMError(f"dlo.record@cleat: the cleat is tuned on the post's FT rope run, "
                       f"but {e}") from None
    run = scan.metadata.get("run", {})
    if "kp" not in run or "kd" not in run:
        return None

    def number(key: str) -> float:
        try:
            v = float(run[key])
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and v >= 0.0):
            raise MFMError(f"dlo.record@cleat: {path}: the 'run' record's {key} = {run[key]!r}: "
                           f"expected a finite number >= 0 (the cleat takes the post's FT "
                           f"rope gains)")
        return v

    zn = {k: number(k) for k in ZN_KEYS if k in run}
    try:
        zn["probes"] = json.loads(run.get("tuning_probes", "[]"))
    except json.JSONDecodeError:
        raise MFMError(f"dlo.record@cleat: {path}: the 'run' record's tuning_probes is not "
                       f"JSON") from None
    return {"kp": number("kp"), "kd": number("kd"), "zn": zn}


def write_run(path, meta: dict, robot: dict, res: dict) -> None:
    """One controller run as MCAP: the ``run`` metadata record, then its messages."""
    from stages.logs.mcap_io import RawLogWriter

    info = res["info"]
    record = {**meta, "source": "simulation",
              "simulator": f"pybullet {package_version('pybullet')}",
              "phases": json.dumps(res["phases"]), "control_hz": robot["control_hz"],
              "physics_hz": robot["physics_hz"], "tuning_probes": json.dumps(res["probes"])}
    for k, v in info.items():
        if k not in ("wall_s", "tuning_wall_s", "rtf"):
            record[k] = (json.dumps(v) if isinstance(v, list | dict | bool) or v is None else
                         repr(v) if isinstance(v, float) else v)
    with open(path, "wb") as f:
        w = RawLogWriter(f, TOPICS)
        w.metadata("run", record)
        w.write_many(res["messages"])
        w.finish()

