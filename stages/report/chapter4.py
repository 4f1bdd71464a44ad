"""Chapter 4 in the report: Table 4.1, rise times, the stability verdicts, Figures 4.6-4.12."""

from __future__ import annotations

import math
from pathlib import Path

from stages.report.model import (
    Report,
    Table,
    compare,
    fmt,
    read_json,
)


def _ch4_claims(rep: Report, body: list, pc: dict, table: dict, fig) -> None:
    """4.5.1.3's claims in words, as numbers from our runs."""
    import numpy as np

    t = Table("ch4_claims", pc["source"] + ": the claims in words, from our runs",
              ["quantity", "ours", "published", "difference", "reading"])
    f_star = {n: float(r["f_star_n"]) for n, r in table.items()}
    for name in ("ft-fishing_line", "ft-rope"):
        if name in table:
            frac = abs(table[name]["force_error_mean_n"]) / f_star[name]
            compare(rep, t, "ch4_claims", f"{name}: |mean error in |f|| / f*", frac,
                    pc["ft_within_fraction"],
                    f"within {pc['ft_within_fraction'] * 100:g} %: "
                    + fmt(frac <= pc["ft_within_fraction"]), pct=True)
    for ctl in ("FT", "FVT"):
        rows = [table[n] for n in (f"{ctl.lower()}-fishing_line", f"{ctl.lower()}-rope")
                if n in table]
        if len(rows) < 2:
            continue
        mean = float(np.mean([r["force_error_mean_n"] for r in rows]))
        std = float(np.mean([r["force_error_std_n"] for r in rows]))
        pm, ps = pc["dlo_averaged_error"][ctl]
        t.add(f"{ctl}: error in |f| averaged over both DLOs (N)", f"{mean:.2f} +- {std:.2f}",
              f"{pm:.1f} +- {ps:.1f}", fmt(mean - pm, 2), "the mean of the two runs' means "
              "and standard deviations")
        rep.numbers.setdefault("ch4_claims", {})[f"{ctl}_dlo_averaged_error_n"] = {
            "ours": [mean, std], "published": [pm, ps]}
        frac = abs(mean) / float(np.mean([r["f_star_n"] for r in rows]))
        compare(rep, t, "ch4_claims", f"{ctl}: |averaged mean error| / f*", frac,
                pc["mean_error_below_fraction"],
                f"under {pc['mean_error_below_fraction'] * 100:g} %: " + fmt(
                    frac < pc["mean_error_below_fraction"]), pct=True)
    rises = {n: r["rise_time_95_s"] for n, r in table.items()}
    slow = [f"{n} {fmt(x)} s" if math.isfinite(x) else f"{n} not reached"
            for n, x in rises.items() if not (math.isfinite(x) and x < pc["rise_time_below_s"])]
    longest = max((x for x in rises.values() if math.isfinite(x)), default=math.nan)
    compare(rep, t, "ch4_claims", "longest 95 % rise time (s)", longest,
            pc["rise_time_below_s"], f"all under {pc['rise_time_below_s']:g} s: " + (
                "yes" if not slow else "no (" + ", ".join(slow) + ")"))
    name = "fvt-fishing_line"
    if f"{name}/angle_force_command_deg" in fig:
        a_fc = np.asarray(fig[f"{name}/angle_force_command_deg"], float)
        a_dc = np.asarray(fig[f"{name}/angle_desired_command_deg"], float)
        keep = np.asarray(fig[f"{name}/t"], float) >= 1.0      # after the step
        a_fc, a_dc = a_fc[keep], a_dc[keep]
        near90 = fmt(float(np.mean(np.abs(a_fc - 90) <= 10)), 2, True)
        compare(rep, t, "ch4_claims", "Figure 4.9b: angle(f_hat, x_hat), median (deg)",
                float(np.median(a_fc)), pc["fig4_9_force_command_deg"],
                f"within 10 deg of 90 in {near90} of the time (fishing line)", digits=1)
        compare(rep, t, "ch4_claims", "Figure 4.9b: angle(x_hat*, x_hat), median (deg)",
                float(np.median(a_dc)), pc["fig4_9_desired_command_deg"],
                f"within 10 deg of 0 in {fmt(float(np.mean(a_dc <= 10)), 2, True)} of the "
                "time (fishing line)", digits=1)
    for ctl in ("FT", "FVT"):
        a, b = table.get(f"{ctl.lower()}-fishing_line"), table.get(f"{ctl.lower()}-rope")
        if not (a and b and math.isfinite(a["rise_time_95_s"])
                and math.isfinite(b["rise_time_95_s"])):
            continue
        faster = "fishing_line" if a["rise_time_95_s"] < b["rise_time_95_s"] else "rope"
        t.add(f"{ctl}: the faster-rising DLO", faster.replace("_", " "),
              pc["faster_dlo"].replace("_", " "), "same" if faster == pc["faster_dlo"]
              else "reversed", "the dissertation credits the line's lower mass and its "
              "stiffness (E = 2.7 GPa); in ours the rope is nearly inextensible (EA 1.2e5 N: "
              "the arm's compliance sets the loop) and the line a 780 N/m series spring "
              "(EA/L), so stiffness favours the rope and only mass the line")
    body.append(("table", t))


def chapter4(ctx, rep: Report, pub: dict, out: Path) -> None:
    import numpy as np

    src = ctx.input("dlo.analysis")
    table = read_json(src / "table41.json")
    cleat = read_json(src / "cleat.json")
    quarantined = {q["run"]: q["reason"] for q in read_json(src / "quarantined.json")}
    stab = read_json(ctx.input("dlo.stability", "stability.json"))
    fig = np.load(src / "figures.npz")
    body = rep.section("Chapter 4: FT and FVT tension control (simulated WAM and DLOs)")
    _table_4_1(rep, body, pub, table, quarantined)
    _deficit(body, table)
    _ft_axes(body, pub, table)
    _rise_increase(rep, body, pub, table)
    _ch4_claims(rep, body, pub["ch4_claims"], table, fig)
    _cleat_table(rep, body, pub, cleat)
    _joint_limits(rep, body, src)
    _stability(rep, body, pub, stab)
    _figures(ctx, body, pub, table, cleat, stab, fig, out)


def _published_verdict(pub: dict) -> str:
    ps = pub["stability"]
    return (f"PD {'stable' if ps['pd_absolutely_stable'] else 'not stable'}, "
            f"PID {'stable' if ps['pid_absolutely_stable'] else 'not'}")


def _table_4_1(rep: Report, body: list, pub: dict, table: dict, quarantined: dict) -> None:
    """Table 4.1 beside the published rows, and its reading."""
    p41 = pub["table_4_1"]
    t = Table("table_4_1", p41["source"] + "; ours: the simulated runs",
              ["controller", "DLO", "error in |f| (N)", "published", "offset angle (deg)",
               "published", "rise time (s)", "published"])
    for name in ("ft-fishing_line", "ft-rope", "fvt-fishing_line", "fvt-rope"):
        r = table.get(name)
        pr = p41[name]
        if r is None:
            why = (f"quarantined: {quarantined[name]}" if name in quarantined
                   else "not run: no log")
            t.add(*name.upper().split("-"), why, "", "", "", "", "")
            continue
        err = f"{r['force_error_mean_n']:.2f} +- {r['force_error_std_n']:.2f}"
        ang = (f"{r['offset_angle_mean_deg']:.2f} +- {r['offset_angle_std_deg']:.2f}"
               if "offset_angle_mean_deg" in r else "-")
        rise = r["rise_time_95_s"]
        rise_s = fmt(rise) if math.isfinite(rise) else "not reached"
        t.add(r["controller"], r["dlo"], err, f"{pr[0]:.2f} +- {pr[1]:.2f}", ang,
              f"{pr[2]:.2f} +- {pr[3]:.2f}" if math.isfinite(pr[2]) else "-", rise_s,
              f"{pr[4]:.2f}")
        rep.numbers.setdefault("table_4_1", {})[name] = {
            "ours": {k: v for k, v in r.items()},
            "published": {"force_error_mean_n": pr[0], "force_error_std_n": pr[1],
                          "offset_angle_mean_deg": pr[2] if math.isfinite(pr[2]) else None,
                          "offset_angle_std_deg": pr[3] if math.isfinite(pr[3]) else None,
                          "rise_time_95_s": pr[4]}}
    body.append(("table", t))
    if table:
        worst = max(table.values(), key=lambda r: abs(r["force_error_mean_n"]))
        within = max(abs(v[0]) for k, v in pub["table_4_1"].items() if k != "source"
                     and k != "f_star_n")
        body.append(("text", "Reading: the simulated controllers hold the tension within "
                     f"{abs(worst['force_error_mean_n']):.2f} N of f* on average (worst: "
                     f"{worst['controller']} with the {worst['dlo']}; published: within "
                     f"{within:.2f} N);"
                     " the FT offset angles and the rise times are compared row by row."))


def _deficit(body: list, table: dict) -> None:
    """Where each post run's mean force error comes from: the proportional loop's terms
    (stages/dlo/analysis.py tension_deficit) beside the run's mean."""
    t = Table("tension_deficit", "Where the post runs' mean error in |f| comes from: a "
              "proportional loop moves the hand only from an error, so each steady motion the "
              "task needs costs a steady error (docs/dlo.md)",
              ["run", "measured (N)", "predicted (N)", "FT: lag, f* (cos delta - 1)",
               "FT: lag from k_P and the reference alone", "FVT: x_hat* toward the pull",
               "hand moving away from the pull", "v away (mm/s)"])
    for name in ("ft-fishing_line", "ft-rope", "fvt-fishing_line", "fvt-rope"):
        d = (table.get(name) or {}).get("tension_deficit")
        if not d:
            continue
        t.add(name, fmt(d["measured_n"]), fmt(d["predicted_n"]), fmt(d.get("lag_n")),
              fmt(d.get("a_priori_lag_n")), fmt(d.get("direction_n")), fmt(d["outward_n"]),
              fmt(d["v_out_mm_s"]))
    if t.rows:
        body.append(("table", t))


def _ft_axes(body: list, pub: dict, table: dict) -> None:
    """The FT runs' per-axis errors and the offset angle's range."""
    ta = Table("ft_axes", pub["ft_axes"]["source"] + " and the offset angle's range",
               ["DLO", "x (N)", "y (N)", "z (N)", "published x / y / z", "offset range (deg)",
                "published range"])
    for name in ("ft-fishing_line", "ft-rope"):
        r = table.get(name)
        if r is None:
            continue
        axes = [f"{r[f'axis_error_{a}_mean_n']:.2f} +- {r[f'axis_error_{a}_std_n']:.2f}"
                for a in "xyz"]
        pa = pub["ft_axes"][name]
        po = pub["ft_offset_range"][name]
        ta.add(r["dlo"], *axes, " / ".join(f"{m:.2f} +- {s:.1f}" for m, s in pa),
               f"{r['offset_angle_min_deg']:.1f} - {r['offset_angle_max_deg']:.1f}",
               f"{po[0]} - {po[1]}")
    body.append(("table", ta))


def _rise_increase(rep: Report, body: list, pub: dict, table: dict) -> None:
    """How much slower the rope rises than the fishing line, and Figure 4.8's correlation."""
    tr = Table("rise_increase", pub["rise_time_increase"]["source"],
               ["quantity", "ours", "published", "difference", "reading"])
    for ctl in ("FT", "FVT"):
        a, b = table.get(f"{ctl.lower()}-fishing_line"), table.get(f"{ctl.lower()}-rope")
        inc = (b["rise_time_95_s"] / a["rise_time_95_s"] - 1.0) if a and b and all(
            math.isfinite(x["rise_time_95_s"]) for x in (a, b)) else "not reached"
        compare(rep, tr, "rise_time_increase", f"{ctl}: rope over fishing line", inc,
                pub["rise_time_increase"][ctl], "", pct=True)
    for name in ("ft-fishing_line", "ft-rope"):
        r = table.get(name)
        if r:
            compare(rep, tr, "fig4_8", f"{name}: r(offset, inverse condition number)",
                    r["offset_vs_inv_cond_r"], None, "Figure 4.8's claim: they move together")
    body.append(("table", tr))


def _cleat_table(rep: Report, body: list, pub: dict, cleat: dict) -> None:
    """The cleat's FVT phases, its feedforward peaks and the rope's passes."""
    tc = Table("cleat", pub["cleat"]["source"] + "; ours: the simulated figure-eight",
               ["phase", "ours (N)", "published (N)", "reading"])
    for ph in ("phase1", "phase4"):
        pm = pub["cleat"][ph]
        if f"{ph}_force_error_mean_n" in cleat:
            ours = (f"{cleat[ph + '_force_error_mean_n']:.2f} +- "
                    f"{cleat[ph + '_force_error_std_n']:.2f}")
        else:
            ours = "not run: FVT never active in this phase"
        tc.add(ph, ours, f"{pm[0]:.2f} +- {pm[1]:.2f}",
               f"FVT active {cleat.get(ph + '_active_s', 0.0):.1f} of "
               f"{cleat.get(ph + '_duration_s', float('nan')):.1f} s; largest force "
               f"{cleat.get(ph + '_peak_n', float('nan')):.1f} N")
    ff = [p for p in ("phase2", "phase3") if p + "_peak_n" in cleat]
    if ff:
        tc.add(" and ".join(ff) + ": largest force (feedforward only)",
               " / ".join(f"{cleat[p + '_peak_n']:.1f} N" for p in ff), "not reported",
               "FVT is off there (4.5.2): nothing regulates the tension")
    if "figure_eight" not in cleat:
        ours, reading = "not measured", ("the log has no DLO shape (simulated runs log "
                                         "/sim/dlo/shape; a real robot would need a camera)")
    else:
        ours = " ".join(cleat["cleat_passes"]) or "no pass"
        reading = ("a figure-eight" if cleat["figure_eight"] else "not a figure-eight (that "
                   "needs the rope over the bar's face between passes behind the two horns; "
                   "docs/dlo.md)")
    tc.add("the rope's passes round the cleat from its tie-off (B/T: behind the bottom/top "
           "horn, F: over the face; +/-: toward the robot's left/right)", ours,
           "a completed figure-eight", reading)
    rep.numbers["cleat"] = {"ours": cleat, "published": pub["cleat"]}
    body.append(("table", tc))


def _joint_limits(rep: Report, body: list, src: Path) -> None:
    """How often a joint came near its limit (when dlo.analysis measured it)."""
    import numpy as np

    lim_path = src / "joint_limits.json"
    if lim_path.exists():
        lim = read_json(lim_path)
        tl = Table("joint_limits", "Diagnostics: how often a joint of the arm came within "
                   f"{next(iter(lim.values()))['margin_deg']:g} deg of its limit (a joint on "
                   "its limit is not moving as the controller commands, and its impulses reach "
                   "the wrist sensor)", ["run", "steps with a joint near a limit",
                                         "joints near a limit (share of steps)",
                                         "closest approach"])
        for name, row in lim.items():
            near = ", ".join(f"J{i + 1} {fmt(f, 2, True)}" for i, f in
                             enumerate(row["fraction"]) if f > 0) or "none"
            k = int(np.argmin(row["closest_deg"]))
            tl.add(name, fmt(row["any_fraction"], 2, True), near,
                   f"J{k + 1} {row['closest_deg'][k]:.1f} deg")
        rep.numbers["joint_limits"] = lim
        body.append(("table", tl))


def _stability(rep: Report, body: list, pub: dict, stab: dict) -> None:
    """The circle criterion's verdicts per DLO, joint and compensator, and their reading."""
    published_verdict = _published_verdict(pub)
    ts = Table("stability", "Absolute stability (circle criterion, eq. 4.10-4.11, per joint "
               "with J J^T folded into the nonlinearity, at the joint configurations of the "
               "post runs): k_max min Re G_i over frequency, worst configuration (stable if "
               "> -1), and the share of configurations that pass",
               ["DLO (k_max)", "joint", "ZN PD", "ZN PID", "controller as run", "published"])
    for dlo, d in stab["dlos"].items():
        g = d["gains"]["as_run"]
        label = "P" if g["kd"] == 0 else "PD"
        for j, r in d["joints"].items():
            ts.add(f"{dlo.replace('_', ' ')} ({d['k_max_n_per_m']:.3g} N/m)", j,
                   *(f"{r[c]['worst_kmax_re']:.3g} ({fmt(r[c]['stable_fraction'], 0, True)})"
                     for c in ("PD", "PID", "as_run")),
                   published_verdict if dlo == "rope" else "-")
        ts.add(f"{dlo.replace('_', ' ')}: verdict", "all", *(
            "stable" if d["verdict"][c] else "not stable" for c in ("PD", "PID", "as_run")),
            f"as run: {label}, k_P {g['kp']:.3g} m/s/N")
        if "verdict_where_dominant" in d:
            ts.add(f"{dlo.replace('_', ' ')}: verdict where diagonal dominance holds "
                   f"({fmt(d['dominant_fraction'], 2, True)} of the configurations)", "all",
                   *("stable" if d["verdict_where_dominant"][c] else "not stable"
                     for c in ("PD", "PID", "as_run")), "")
    for row in stab.get("not_analysed", []):
        ts.add(row["dlo"].replace("_", " "), "-", "not analysed: " + row["reason"], "", "", "")
    rep.numbers["stability"] = {"ours": stab, "published": pub["stability"]}
    body.append(("table", ts))
    rope = stab["dlos"]["rope"]
    body.append(("text", "Reading: with the rope, ZN's PD absolutely stable on every joint at "
                 f"every configuration: {fmt(rope['verdict']['PD'])}, at those where 4.4.3's "
                 "diagonal dominance holds (no joint's share a_i b_i negative): "
                 f"{fmt(rope.get('verdict_where_dominant', {}).get('PD'))}; ZN's PID: "
                 f"{fmt(rope['verdict']['PID'])} (published: {published_verdict}); the "
                 f"controller that ran: {fmt(rope['verdict']['as_run'])}. Where the damped "
                 "least-squares inverse drives two joints against each other (a share below "
                 "zero, another above one) the per-joint loops are not the system's and a "
                 "failing joint there says little. The criterion is sufficient, not "
                 "necessary. Units: the compensator is Cartesian (m/s per N) and the DLO's "
                 "stiffness too (N/m); joint i alone carries a share a_i b_i of the Cartesian "
                 "loop gain (a_i = (J_v^T d)_i, the torque per newton along the DLO; b_i the "
                 "joint velocity the damped least-squares inverse commands per m/s along it; "
                 "the shares sum to "
                 f"{rope['gain_share_sum'][0]:.4f}-{rope['gain_share_sum'][1]:.4f} here) and "
                 "sees the stiffness k a_i^2, so eq. 4.11 becomes Re G_i > -1/k_max with G_i = "
                 "(a_i b_i K_m C_v C_f + a_i^2) / ((J s + B) + K_m C_v) / s (docs/dlo.md)."))
    body.append(("text", "Motor parameters: the gear ratios are the WAM's (openwam); the rotor "
                 "inertia, viscous friction and velocity-loop gains are estimates stated in "
                 "params.toml ([dlo.stability]), so the margins are indicative; the PID "
                 "verdict does not depend on them (its integrator makes Re H -> -inf as "
                 "w -> 0)."))



def _figures(ctx, body: list, pub: dict, table: dict, cleat: dict, stab: dict, fig,
             out: Path) -> None:
    """Figures 4.6 and 4.8-4.12 and the cleat's rope."""
    import numpy as np

    from stages.report import figures

    rope = stab["dlos"]["rope"]
    ny = np.load(ctx.input("dlo.stability", "nyquist.npz"))
    j1 = next(iter(rope["joints"]))
    figures.nyquist(ny["w"], {c: ny[f"rope/{j1}/{c}/re"] + 1j * ny[f"rope/{j1}/{c}/im"]
                              for c in ("PD", "PID")}, -1.0 / rope["k_max_n_per_m"],
                    out / "figures" / "fig4_6_nyquist.png")
    body.append(("figure", "fig4_6_nyquist.png", f"Figure 4.6: Nyquist plot of G(jw) of {j1} "
                 "(rope, its worst configuration) for ZN's PD and PID force compensators "
                 "against -1/k_max."))
    ft = [n for n in ("ft-fishing_line", "ft-rope") if f"{n}/t" in fig]
    fvt = [n for n in ("fvt-fishing_line", "fvt-rope") if f"{n}/t" in fig]
    f_star = float(next(iter(table.values()))["f_star_n"]) if table else float(
        pub["table_4_1"]["f_star_n"])
    figures.twin_series({n: fig[f"{n}/t"] for n in ft}, {n: fig[f"{n}/offset_deg"] for n in ft},
                        {n: fig[f"{n}/inv_cond"] for n in ft}, "offset angle (deg)",
                        "inverse condition number", "Figure 4.8: FT offset angle and "
                        "manipulability", out / "figures" / "fig4_8_offset.png")
    body.append(("figure", "fig4_8_offset.png", "Figure 4.8: FT controller: angular offset of "
                 "the force from its reference (blue; fishing line dotted, rope solid) and the "
                 "inverse condition number of the linear Jacobian (red)."))
    if "fvt-fishing_line/t" in fig:
        n = "fvt-fishing_line"
        figures.fvt_internals(fig[f"{n}/t"], fig[f"{n}/u_f"], fig[f"{n}/angle_force_command_deg"],
                              fig[f"{n}/angle_desired_command_deg"],
                              out / "figures" / "fig4_9_fvt_internals.png",
                              "Figure 4.9: FVT internals, fishing line")
        body.append(("figure", "fig4_9_fvt_internals.png", "Figure 4.9: the FVT's u_f and the "
                     "angles between f_hat and x_hat (blue) and x_hat* and x_hat (red)."))
    figures.twin_series({n: fig[f"{n}/t"] for n in fvt}, {n: fig[f"{n}/force_mag"] for n in fvt},
                        {n: fig[f"{n}/inv_cond"] for n in fvt}, "|f| (N)",
                        "inverse condition number", "Figure 4.10: FVT force and "
                        "manipulability", out / "figures" / "fig4_10_fvt_force.png",
                        hline=f_star)
    body.append(("figure", "fig4_10_fvt_force.png", "Figure 4.10: FVT force magnitude (blue) "
                 "against f* (green) and the inverse condition number (red)."))
    figures.step_responses({n: (fig[f"{n}/step_t"], fig[f"{n}/step_force_mag"])
                            for n in ft + fvt}, f_star, out / "figures" / "fig4_11_steps.png")
    body.append(("figure", "fig4_11_steps.png", "Figure 4.11: the force step at the start of "
                 "each run (FT red, FVT blue; fishing line dotted, rope solid)."))
    bounds = [e[0] for e in cleat["phase_bounds_s"] if e[2] == "start" and e[1] != "phase1"]
    figures.cleat_phases(fig["cleat/t"], fig["cleat/force_mag"], bounds, f_star,
                         out / "figures" / "fig4_12_cleat.png")
    body.append(("figure", "fig4_12_cleat.png", "Figure 4.12: force magnitude through the cleat "
                 "task's phases (red dotted: phase boundaries and FVT stage 1's start)."))
    shapes = {k.split("/")[-1]: fig[k] for k in fig.files if k.startswith("cleat/shape/")}
    if shapes:
        figures.cleat_shapes(shapes, cleat["geometry"], cleat.get("passes_after", {}),
                             out / "figures" / "cleat_rope.png")
        body.append(("figure", "cleat_rope.png", "The simulated rope from its tie-off (o) to the "
                     "hand (x) at the end of each cleat phase, seen from the robot (light grey: "
                     "the bar, its ends the horns; dark: the stem behind it; orange: where the "
                     "rope lies behind the bar): the simulator's ground truth, logged on "
                     "/sim/dlo/shape."))
