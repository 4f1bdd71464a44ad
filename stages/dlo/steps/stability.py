"""``dlo.stability``: the circle criterion of 4.4.3 for the WAM's four proximal joints, in
consistent units, at the configurations the post runs went through.

For each DLO (rope, fishing line) and joint, G_i(s) = (a_i b_i K_m C_v C_f + a_i^2) /
((J s + B) + K_m C_v) / s (eq. 4.11 in joint units with J J^T folded into the nonlinearity,
stages/dlo/stability.py), with the joint's reflected motor parameters (K_m, J, B), a PI motor
velocity loop C_v and a Cartesian force compensator C_f (m/s per N); a_i and b_i from the
WAM's Jacobian at joint angles logged in the DLO's FT and FVT runs (``configurations`` of them
per run, after ``transient_s``) and the logged force's direction, brought into the base frame
by the rotation that maps the logged task-frame grasp positions onto the joint encoders'. The
DLO is a static nonlinearity in [0, k_max] with k_max = EA / L0 of that DLO. Absolutely
stable where Re G_i(jw) > -1/k_max at every frequency (eq. 4.10), at every configuration.

Compensators, from the DLO's Ziegler-Nichols probe (K_u, T_u in its FT run's metadata): ZN's
PD (k_P = 0.8 K_u, k_D = k_P T_u / 8), ZN's PID (k_P = 0.6 K_u, k_I = 1.2 K_u / T_u,
k_D = 0.075 K_u T_u, the counterpart of the dissertation's pilot-study PID), and the
controller that ran (the FT run's k_P, k_D and derivative filter; the FVT loop linearised
about u_f = 0 is x* times its own gains, which the recording sets to the FT loop's: checked
here).
Outputs: stability.json (per DLO, compensator and joint: stable at every configuration, the
fraction of configurations that pass, stable at every configuration where 4.4.3's diagonal
dominance holds (every joint's share a_i b_i >= 0), the worst k_max min Re G_i and its
frequency; the couplings a_i, a_i b_i) and nyquist.npz (w, and per DLO/joint/compensator Re
and Im of G_i at the joint's worst configuration for each compensator).
"""

from __future__ import annotations

from pipeline import MFMError, stage


@stage("dlo.stability", inputs=["dlo.record@post"],
       params=["dlo.stability", "dlo.rope", "dlo.fishing_line", "dlo.robot.sensor_length",
               "dlo.robot.hand_length", "dlo.robot.dls_damping", "dlo.post.dlos",
               "dlo.analysis.on_bad_run"],
       outputs=["stability.json", "nyquist.npz"])
def stability(ctx) -> None:
    """Read the post runs, analyse each DLO (stages/dlo/stability.py), write the verdicts."""
    import json
    import math

    import numpy as np

    from stages.dlo.stability import analyse_dlo

    s = ctx.params.table("dlo.stability")
    w = np.logspace(s["w_min_log10"], s["w_max_log10"], int(s["points"]))
    names = list(s["joints"])
    result = {"method": "eq. 4.11 per joint, J J^T folded into the nonlinearity "
                        "(stages/dlo/stability.py)", "dlos": {}, "not_analysed": []}
    arrays = {"w": w}
    dlos = list(ctx.params["dlo.post.dlos"])
    if "rope" not in dlos:
        raise MFMError("dlo.stability: dlo.post.dlos has no \"rope\" (4.4.3 analyses the "
                       "braided rope's k_max)")
    for dlo in sorted(dlos, key=lambda x: x != "rope"):
        read = _read_dlo(ctx, dlo)
        if read is None:
            result["not_analysed"].append({"dlo": dlo, "reason": "a damaged or missing run "
                                           "(see dlo.analysis's quarantine list)"})
            continue
        meta, gains, comps, configs, run_rows = read
        props = ctx.params.table(f"dlo.{dlo}")
        ea = props["youngs_modulus"] * math.pi * props["diameter"] ** 2 / 4.0
        free_length = float(meta["free_length_m"])
        k_max = ea / free_length
        out, curves = analyse_dlo(configs, comps, s, names, k_max, w)
        result["dlos"][dlo] = {"k_max_n_per_m": k_max, "ea_n": ea, "free_length_m": free_length,
                               "gains": gains, "runs": run_rows, **out}
        arrays |= {f"{dlo}/{k}": v for k, v in curves.items()}
        for name, row in out["joints"].items():
            ctx.log.info("%s %s: PD %s, PID %s, as run %s (worst k_max Re G %.3g / %.3g / "
                         "%.3g; stable if > -1)", dlo, name, *(
                             "stable" if row[c]["stable"] else "NOT" for c in comps),
                         *(row[c]["worst_kmax_re"] for c in comps))
    (ctx.out / "stability.json").write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
    with open(ctx.out / "nyquist.npz", "wb") as fh:
        np.savez(fh, **arrays)
    v = {d: r["verdict"] for d, r in result["dlos"].items()}
    ctx.metrics({"pd_stable_all": all(x["PD"] for x in v.values()),
                 "pid_stable_all": all(x["PID"] for x in v.values()),
                 "as_run_stable_all": all(x["as_run"] for x in v.values()),
                 "k_max_rope_n_per_m": result["dlos"]["rope"]["k_max_n_per_m"]})


def _read_dlo(ctx, dlo: str):
    """A DLO's FT (and FVT) runs: its metadata, the compensators, the couplings at the sampled
    configurations and a row per run; None when a run of a DLO other than the rope is damaged
    and dlo.analysis.on_bad_run = "quarantine" (the rope's must read: 4.4.3 is about it)."""
    import numpy as np

    from stages.dlo.logs import read_joint_states, read_run
    from stages.dlo.stability import compensators, fvt_linearisation_mismatch, run_couplings
    from stages.logs.reader import LogError
    from stages.robot.wam import kinematics

    s = ctx.params.table("dlo.stability")
    folder = ctx.input("dlo.record@post", "dlo/post")
    tool = (0.0, 0.0, ctx.params["dlo.robot.sensor_length"] + ctx.params["dlo.robot.hand_length"])
    ft_path = folder / f"ft-{dlo}.mcap"
    try:
        if not ft_path.exists():
            raise MFMError(f"dlo.stability: {ft_path} is missing (the FT run with the "
                           f"{dlo} gives the compensator gains and the configurations)")
        paths = [ft_path] + [p for p in [folder / f"fvt-{dlo}.mcap"] if p.exists()]
        logs = [(p, read_run(p), read_joint_states(p)) for p in paths]
    except (LogError, MFMError) as exc:
        if dlo == "rope" or ctx.params["dlo.analysis.on_bad_run"] != "quarantine":
            raise
        ctx.log.warning("dlo.stability: %s left out: %s", dlo, exc)
        return None
    meta = logs[0][1]["meta"]
    gains, comps = compensators(meta)
    configs, run_rows = [], []
    for path, run, js in logs:
        if run["meta"]["controller"] == "FVT":
            why = fvt_linearisation_mismatch(run["meta"], gains["as_run"])
            if why:
                raise MFMError(f"dlo.stability: {path.name}: {why}")
        k = np.clip(np.searchsorted(js["stamp"], run["stamp"]), 0, len(js["stamp"]) - 1)
        if not np.array_equal(js["stamp"][k], run["stamp"]):
            raise MFMError(f"dlo.stability: {path.name}: /wam/joint_states does not carry "
                           f"a sample at every control step (expected equal stamps)")
        try:
            c, resid, n = run_couplings(js["position"][k], run["grasp_position"], run["force"],
                                        run["t"], lambda q: kinematics(q, tool),
                                        float(s["transient_s"]), int(s["configurations"]),
                                        float(ctx.params["dlo.robot.dls_damping"]))
        except ValueError as e:
            raise MFMError(f"dlo.stability: {path.name}: {e}") from None
        configs += c
        run_rows.append({"run": path.stem, "task_fit_residual_m": resid, "configurations": n})
    return meta, gains, comps, configs, run_rows
