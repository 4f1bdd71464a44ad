"""``dlo.stability``: the circle criterion of 4.4.3 for the WAM's four proximal joints.

For each joint, H(s) of eq. 4.11 with the joint's reflected motor parameters (K_m, J, B), a PI
motor velocity loop C_v and a force compensator C_f, PD or PID; the DLO is a static
nonlinearity in the sector [0, k_max] with k_max = EA / L0 of the braided rope. The loop is
absolutely stable if Re H(jw) > -1/k_max at every frequency (eq. 4.10).

Gains: from the rope's Ziegler-Nichols probe recorded with the post task (K_u, T_u in the run's
metadata): the PD compensator by ZN's PD rule (k_P = 0.8 K_u, k_D = k_P T_u / 8), the PID one
by ZN's PID rule (k_P = 0.6 K_u, k_I = 1.2 K_u / T_u, k_D = 0.075 K_u T_u), the counterpart of
the dissertation's pilot-study PID gains; also the P controller the runs used (k_D off).
Outputs: stability.json (per joint and compensator:
stable, the smallest Re H and its frequency, the bound) and nyquist.npz (w, Re H, Im H).
"""

from __future__ import annotations

from pipeline import MFMError, stage


@stage("dlo.stability", inputs=["dlo.record@post"], params=["dlo.stability", "dlo.rope"],
       outputs=["stability.json", "nyquist.npz"])
def stability(ctx) -> None:
    import json
    import math

    import numpy as np

    from stages.dlo.logs import read_run
    from stages.dlo.stability import circle_criterion, loop_transfer, pd, pi, pid

    s = ctx.params.table("dlo.stability")
    rope = ctx.params.table("dlo.rope")
    path = ctx.input("dlo.record@post", "dlo/post") / "ft-rope.mcap"
    if not path.exists():
        raise MFMError(f"dlo.stability: {path} is missing (the FT run with the rope gives the "
                       f"compensator gains)")
    meta = read_run(path)["meta"]
    ku, tu = float(meta["k_u"]), float(meta["t_u"])
    kp, kd = 0.8 * ku, 0.8 * ku * tu / 8.0
    ea = rope["youngs_modulus"] * math.pi * rope["diameter"] ** 2 / 4.0
    k_max = ea / s["free_length"]
    compensators = {"PD": pd(kp, kd), "PID": pid(0.6 * ku, 1.2 * ku / tu, 0.075 * ku * tu),
                    "P_as_run": pd(float(meta["kp"]), float(meta["kd"]))}
    w = np.logspace(s["w_min_log10"], s["w_max_log10"], int(s["points"]))
    result = {"k_max_n_per_m": k_max, "bound": -1.0 / k_max, "rope_ea_n": ea,
              "gains": {"PD": {"kp": kp, "kd": kd},
                        "PID": {"kp": 0.6 * ku, "ki": 1.2 * ku / tu, "kd": 0.075 * ku * tu},
                        "P_as_run": {"kp": float(meta["kp"]), "kd": float(meta["kd"])}},
              "joints": {}}
    arrays = {"w": w}
    for j, name in enumerate(s["joints"]):
        n = s["gear_ratio"][j]
        km = s["torque_constant"][j] * n
        jj = s["rotor_inertia"][j] * n * n + s["link_inertia"][j]
        b = s["viscous_friction"][j]
        cv = pi(s["velocity_kp"][j], s["velocity_ki"][j])
        row = {"K_m": km, "J": jj, "B": b}
        for cname, cf in compensators.items():
            num, den = loop_transfer(km, jj, b, cv, cf)
            res = circle_criterion(num, den, k_max, w)
            row[cname] = {"stable": res["stable"], "min_real": res["min_real"],
                          "at_w_rad_s": res["at_w"]}
            arrays[f"{name}/{cname}/re"] = res["h"].real
            arrays[f"{name}/{cname}/im"] = res["h"].imag
        result["joints"][name] = row
        ctx.log.info("%s: PD %s (min Re H %.3g), PID %s (min Re H %.3g), bound %.3g", name,
                     "stable" if row["PD"]["stable"] else "NOT absolutely stable",
                     row["PD"]["min_real"], "stable" if row["PID"]["stable"] else
                     "NOT absolutely stable", row["PID"]["min_real"], -1.0 / k_max)
    (ctx.out / "stability.json").write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
    with open(ctx.out / "nyquist.npz", "wb") as fh:
        np.savez(fh, **arrays)
    ctx.metrics({"pd_stable_all": all(r["PD"]["stable"] for r in result["joints"].values()),
                 "pid_stable_all": all(r["PID"]["stable"] for r in result["joints"].values()),
                 "k_max_n_per_m": k_max})
