"""``dlo.gain_trial``: one simulated cleat run with given FVT gains, scored by its force error.

Not a recording: nothing goes to data_raw/. It exists for gain sweeps (sweeps/fvt-gains-cleat.toml,
the automated tuning the dissertation leaves for future work, 5.2.3): `mfm sweep` varies
``dlo.gain_trial.kp``, ``kd`` and ``gamma_1`` and minimises the RMS force error while FVT is
active, among the variants whose rope ends in a figure-eight (``eight_force_error_rms_n``).
Output: result.json (the phase-wise errors, the horn wraps) and the same as metrics.
"""

from __future__ import annotations

from pipeline import stage


@stage("dlo.gain_trial", params=["dlo.gain_trial", "dlo.cleat", "dlo.robot", "wam", "dlo.rope",
                                 "dlo.tuning.derivative_filter_n"],
       outputs=["result.json"])
def gain_trial(ctx) -> None:
    import json
    import math

    import numpy as np

    from stages.dlo.sim.cleat_task import CLEAT_PHASES, demonstration, run_cleat
    from stages.dlo.sim.record import derivative_tau, dlo_from, robot_config
    from stages.dlo.sim.testbed import Scene

    g = ctx.params.table("dlo.gain_trial")
    cleat = dict(ctx.params.table("dlo.cleat"), kp=g["kp"], kd=g["kd"], gamma_1=g["gamma_1"])
    cleat["derivative_tau"] = derivative_tau(g["kp"], g["kd"],
                                             ctx.params["dlo.tuning.derivative_filter_n"])
    robot = robot_config({**ctx.params.table("dlo.robot"), **ctx.params.table("wam")})
    scene = Scene(kind="cleat", hand_pitch_deg=float(cleat["hand_pitch_deg"]))
    seed = ctx.seed("cleat")
    rope = dlo_from(ctx.params, "rope")
    demo = demonstration(scene, cleat, rope.sim_radius, np.random.default_rng(seed),
                         hz=robot.control_hz)
    log = run_cleat(rope, robot, scene, cleat, demo, seed)
    a = log.array()
    mag = np.linalg.norm(a[:, 1:4], axis=1)
    phase = np.array([r[1] for r in log.rows])
    active = np.array([r[2] for r in log.rows])
    out = {"kp": g["kp"], "kd": g["kd"], "gamma_1": g["gamma_1"],
           "cleat_passes": log.info["cleat_passes"],
           "figure_eight": log.info["figure_eight"]}
    errs = []
    for i, name in enumerate(CLEAT_PHASES):
        m = (phase == i) & active
        if m.any():
            e = mag[m] - cleat["f_star"]
            out[f"{name}_force_error_mean_n"] = float(e.mean())
            out[f"{name}_force_error_std_n"] = float(e.std())
            errs.append(e)
    allerr = np.concatenate(errs) if errs else np.array([math.inf])
    out["force_error_rms_n"] = float(np.sqrt(np.mean(allerr ** 2)))
    # the sweeps' objective: a variant whose rope does not end in a figure-eight has none (the
    # sweep then lists it as failed, with this metric's value), however small its force error
    out["eight_force_error_rms_n"] = out["force_error_rms_n"] if out["figure_eight"] else None
    (ctx.out / "result.json").write_text(json.dumps(out, indent=2, sort_keys=True) + "\n")
    ctx.metrics(out)
