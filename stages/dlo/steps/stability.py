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
    import json
    import math

    import numpy as np

    from stages.dlo.logs import read_joint_states, read_run
    from stages.dlo.stability import (
        circle_criterion,
        joint_coupling,
        loop_transfer,
        pd,
        pi,
        pid,
        task_rotation,
        with_force_filter,
    )
    from stages.logs.reader import LogError
    from stages.robot.wam import kinematics

    s = ctx.params.table("dlo.stability")
    tool = (0.0, 0.0, ctx.params["dlo.robot.sensor_length"] + ctx.params["dlo.robot.hand_length"])
    folder = ctx.input("dlo.record@post", "dlo/post")
    w = np.logspace(s["w_min_log10"], s["w_max_log10"], int(s["points"]))
    names = list(s["joints"])
    index = [int(n[1:]) - 1 for n in names]
    result = {"method": "eq. 4.11 per joint, J J^T folded into the nonlinearity "
                        "(stages/dlo/stability.py)", "dlos": {}, "not_analysed": []}
    arrays = {"w": w}
    # the rope is the dissertation's case (its k_max is the rope's): its FT run must read;
    # another DLO's damaged run is left out under dlo.analysis.on_bad_run = "quarantine"
    quarantine = ctx.params["dlo.analysis.on_bad_run"] == "quarantine"
    dlos = list(ctx.params["dlo.post.dlos"])
    if "rope" not in dlos:
        raise MFMError("dlo.stability: dlo.post.dlos has no \"rope\" (4.4.3 analyses the "
                       "braided rope's k_max)")
    for dlo in sorted(dlos, key=lambda x: x != "rope"):
        ft_path = folder / f"ft-{dlo}.mcap"
        try:
            if not ft_path.exists():
                raise MFMError(f"dlo.stability: {ft_path} is missing (the FT run with the "
                               f"{dlo} gives the compensator gains and the configurations)")
            paths = [ft_path] + [p for p in [folder / f"fvt-{dlo}.mcap"] if p.exists()]
            logs = [(p, read_run(p), read_joint_states(p)) for p in paths]
        except (LogError, MFMError) as exc:
            if dlo == "rope" or not quarantine:
                raise
            ctx.log.warning("dlo.stability: %s left out: %s", dlo, exc)
            result["not_analysed"].append({"dlo": dlo, "reason": "a damaged or missing run "
                                           "(see dlo.analysis's quarantine list)"})
            continue
        meta = logs[0][1]["meta"]
        ku, tu = float(meta["k_u"]), float(meta["t_u"])
        props = ctx.params.table(f"dlo.{dlo}")
        ea = props["youngs_modulus"] * math.pi * props["diameter"] ** 2 / 4.0
        free_length = float(meta["free_length_m"])
        k_max = ea / free_length
        # ZN's PD as the recording computed it (tasks.ziegler_nichols), from its metadata
        gains = {"PD": {"kp": float(meta["zn_kp"]), "kd": float(meta["zn_kd"])},
                 "PID": {"kp": 0.6 * ku, "ki": 1.2 * ku / tu, "kd": 0.075 * ku * tu},
                 "as_run": {"kp": float(meta["kp"]), "kd": float(meta["kd"]),
                            "derivative_tau_s": float(meta.get("derivative_tau_s", 0.0)),
                            "force_tau_s": float(meta.get("force_tau_s", 0.0))}}
        comps = {"PD": pd(gains["PD"]["kp"], gains["PD"]["kd"]),
                 "PID": pid(gains["PID"]["kp"], gains["PID"]["ki"], gains["PID"]["kd"]),
                 "as_run": with_force_filter(pd(gains["as_run"]["kp"], gains["as_run"]["kd"],
                                                gains["as_run"]["derivative_tau_s"]),
                                             gains["as_run"]["force_tau_s"])}
        configs, run_rows = [], []
        for path, run, js in logs:
            m = run["meta"]
            if m["controller"] == "FVT":
                # the FVT loop linearised about u_f = 0: x* (k_P + k_D s)
                lin = {k: float(m["speed_m_s"]) * float(m[k]) for k in ("kp", "kd")}
                if not all(math.isclose(lin[k], gains["as_run"][k], rel_tol=1e-6, abs_tol=1e-12)
                           for k in lin):
                    raise MFMError(f"dlo.stability: {path.name}: the FVT loop linearised "
                                   f"(x* k_P = {lin['kp']:.4g}, x* k_D = {lin['kd']:.4g}) is "
                                   f"not the FT run's ({gains['as_run']['kp']:.4g}, "
                                   f"{gains['as_run']['kd']:.4g}); this analysis assumes it is")
            k = np.searchsorted(js["stamp"], run["stamp"])
            k = np.clip(k, 0, len(js["stamp"]) - 1)
            if not np.array_equal(js["stamp"][k], run["stamp"]):
                raise MFMError(f"dlo.stability: {path.name}: /wam/joint_states does not carry "
                               f"a sample at every control step (expected equal stamps)")
            q = js["position"][k]
            # the rotation is fitted on every 25th step (50 ms): a few hundred points fix it
            fit = np.arange(0, len(q), 25)
            base = np.array([kinematics(q[i], tool)[0] for i in fit])
            rot, resid = task_rotation(run["grasp_position"][fit], base)
            use = np.flatnonzero(run["t"] >= float(s["transient_s"]))
            if len(use) == 0:
                raise MFMError(f"dlo.stability: {path.name} ends before transient_s = "
                               f"{s['transient_s']} s")
            pick = use[np.linspace(0, len(use) - 1, int(s["configurations"])).round()
                       .astype(int)]
            for i in pick:
                f = run["force"][i]
                if np.linalg.norm(f) < 1e-9:
                    continue
                # the hand stretches the DLO by moving against its pull
                d = -(rot @ f) / np.linalg.norm(f)
                jac = kinematics(q[i], tool)[2]
                configs.append(joint_coupling(jac, d, float(ctx.params["dlo.robot.dls_damping"])))
            run_rows.append({"run": path.stem, "task_fit_residual_m": resid,
                             "configurations": int(len(pick))})
        a = np.array([c[0] for c in configs])
        b = np.array([c[1] for c in configs])
        # 4.4.3's diagonal dominance: every analysed joint moves with its own coupling (a share
        # a_i b_i >= 0); where the inverse drives two joints against each other (shares of
        # opposite sign, e.g. J1 and J3 with the wrist on a limit) the per-joint loops are not
        # the system's, and the verdict is also given over the dominant configurations alone
        dominant = ((a * b)[:, index] >= 0.0).all(axis=1)
        dlo_out = {"k_max_n_per_m": k_max, "ea_n": ea, "free_length_m": free_length,
                   "gains": gains, "runs": run_rows, "configurations": len(configs),
                   "gain_share_sum": [float((a * b).sum(1).min()), float((a * b).sum(1).max())],
                   "dominant_fraction": float(dominant.mean()), "joints": {}}
        for pos, (name, ji) in enumerate(zip(names, index, strict=True)):
            # the motor parameters are lists parallel to `joints`; ji is the Jacobian's column
            n = s["gear_ratio"][pos]
            km = s["torque_constant"][pos] * n
            jj = s["rotor_inertia"][pos] * n * n + s["link_inertia"][pos]
            bb = s["viscous_friction"][pos]
            cv = pi(s["velocity_kp"][pos], s["velocity_ki"][pos])
            row = {"K_m": km, "J": jj, "B": bb,
                   "a_m": [float(np.abs(a[:, ji]).min()), float(np.abs(a[:, ji]).max())],
                   "gain_share": [float((a[:, ji] * b[:, ji]).min()),
                                  float((a[:, ji] * b[:, ji]).max())]}
            for cname, cf in comps.items():
                worst, passed, passed_dominant = None, 0, 0
                for c in range(len(configs)):
                    num, den = loop_transfer(km, jj, bb, cv, cf, gain=a[c, ji] * b[c, ji],
                                             coupling=a[c, ji] ** 2)
                    res = circle_criterion(num, den, k_max, w)
                    passed += res["stable"]
                    passed_dominant += bool(res["stable"] and dominant[c])
                    if worst is None or res["min_real"] < worst["min_real"]:
                        worst = res
                row[cname] = {"stable": passed == len(configs),
                              "stable_fraction": passed / len(configs),
                              "stable_where_dominant": bool(passed_dominant == dominant.sum()),
                              "worst_kmax_re": worst["min_real"] * k_max,
                              "at_w_rad_s": worst["at_w"]}
                arrays[f"{dlo}/{name}/{cname}/re"] = worst["h"].real
                arrays[f"{dlo}/{name}/{cname}/im"] = worst["h"].imag
            dlo_out["joints"][name] = row
            ctx.log.info("%s %s: PD %s, PID %s, as run %s (worst k_max Re G %.3g / %.3g / "
                         "%.3g; stable if > -1)", dlo, name, *(
                             "stable" if row[c]["stable"] else "NOT" for c in comps),
                         *(row[c]["worst_kmax_re"] for c in comps))
        dlo_out["verdict"] = {c: all(r[c]["stable"] for r in dlo_out["joints"].values())
                              for c in comps}
        dlo_out["verdict_where_dominant"] = {
            c: all(r[c]["stable_where_dominant"] for r in dlo_out["joints"].values())
            for c in comps}
        result["dlos"][dlo] = dlo_out
    (ctx.out / "stability.json").write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
    with open(ctx.out / "nyquist.npz", "wb") as fh:
        np.savez(fh, **arrays)
    v = {d: r["verdict"] for d, r in result["dlos"].items()}
    ctx.metrics({"pd_stable_all": all(x["PD"] for x in v.values()),
                 "pid_stable_all": all(x["PID"] for x in v.values()),
                 "as_run_stable_all": all(x["as_run"] for x in v.values()),
                 "k_max_rope_n_per_m": result["dlos"]["rope"]["k_max_n_per_m"]})
