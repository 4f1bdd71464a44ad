"""``dlo.analysis``: Table 4.1 and the data of Figures 4.8-4.11 from the post-wrapping logs.

Per run (controller x DLO), after the first ``transient_s`` of the step (the rise time is
measured on the step itself):
  error in force magnitude |f| - f* (mean, std), per-axis errors f_i - f*_i (FT), the offset
  angle between the measured and reference force vectors (FT: mean, std, min, max), the 95 %
  rise time of the force magnitude (stages/dlo/analysis.py defines it), the FVT internals of
  Figure 4.9 (u_f; angle between f_hat and the commanded direction; angle between the desired
  and commanded directions), the inverse condition number's range and its correlation with the
  FT offset angle (the claim of Figure 4.8), and where the mean force error comes from
  (``tension_deficit``: the proportional loop's cost of the steady motions the task needs).
The cleat run: the force error while FVT is active in phases 1 and 4 (Figure 4.12).
Every log is checked (stages/dlo/logs.py: complete, CRCs, topics, finite values, time order,
the cleat's phase markers) and each post run that dlo.post's controllers x DLOs expect must be
there; a bad one fails the stage, or with ``dlo.analysis.on_bad_run = "quarantine"`` is left
out of Table 4.1 and listed in quarantined.json (the cleat's single run is never left out).
Outputs: table41.json (everything above, per run), cleat.json, figures.npz (time series
decimated to 50 Hz: t, |f|, offset angle, inverse condition number, u_f, the two angles, per
run; the cleat's |f|, phase and active flag), and metrics.
"""

from __future__ import annotations

from pipeline import MFMError, stage


def summarise(run: dict, transient_s: float) -> dict:
    import numpy as np

    from stages.dlo.analysis import force_magnitude_error, offset_angle_deg, rise_time_95

    t, f = run["t"], run["force"]
    f_star = float(run["force_magnitude_reference"][0])
    mag = np.linalg.norm(f, axis=1)
    keep = t >= transient_s
    err = force_magnitude_error(f[keep], f_star)
    ctl = run["meta"]["controller"]
    out = {
        "controller": ctl, "dlo": run["meta"].get("dlo", "?"), "f_star_n": f_star,
        "samples": int(keep.sum()), "duration_s": float(t[-1]),
        "force_error_mean_n": float(err.mean()), "force_error_std_n": float(err.std()),
        "rise_time_95_s": rise_time_95(t, mag, f_star, 0.0),
        "inv_cond_min": float(run["inverse_condition_number"][keep].min()),
        "inv_cond_max": float(run["inverse_condition_number"][keep].max()),
        "kp": float(run["meta"].get("kp", "nan")), "kd": float(run["meta"].get("kd", "nan")),
        "k_u": float(run["meta"].get("k_u", "nan")), "t_u_s": float(run["meta"].get("t_u", "nan")),
        "wrap_deg": float(run["meta"].get("wrap_deg", "nan")),
    }
    if ctl == "FT":
        ref = run["force_reference"]
        ang = offset_angle_deg(f[keep], ref[keep])
        axis_err = f[keep] - ref[keep]
        out.update({
            "offset_angle_mean_deg": float(ang.mean()), "offset_angle_std_deg": float(ang.std()),
            "offset_angle_min_deg": float(ang.min()), "offset_angle_max_deg": float(ang.max()),
            **{f"axis_error_{a}_mean_n": float(axis_err[:, i].mean()) for i, a in enumerate("xyz")},
            **{f"axis_error_{a}_std_n": float(axis_err[:, i].std()) for i, a in enumerate("xyz")},
            "offset_vs_inv_cond_r": _corr(ang, run["inverse_condition_number"][keep]),
        })
    else:
        v_cmd, v_ref = run["command_velocity"], run["velocity_reference"]
        a_fc = offset_angle_deg(f[keep], v_cmd[keep])
        a_dc = offset_angle_deg(v_ref[keep], v_cmd[keep])
        out.update({
            "u_f_mean": float(run["u_f"][keep].mean()), "u_f_std": float(run["u_f"][keep].std()),
            "angle_force_command_mean_deg": float(a_fc.mean()),
            "angle_desired_command_mean_deg": float(a_dc.mean()),
            "angle_desired_command_max_deg": float(a_dc.max()),
            "error_vs_inv_cond_r": _corr(np.abs(err), run["inverse_condition_number"][keep]),
        })
    out["tension_deficit"] = _deficit(run, keep, ctl, out["kp"], f_star)
    return out


def _deficit(run: dict, keep, ctl: str, kp: float, f_star: float) -> dict | None:
    """Where the mean force error comes from (stages/dlo/analysis.py tension_deficit), for a
    run whose metadata state the proportional gain; None otherwise."""
    import math

    from stages.dlo.analysis import tension_deficit

    if not (math.isfinite(kp) and kp > 0) or ctl not in ("FT", "FVT"):
        return None
    import numpy as np

    ref = run["force_reference"] if ctl == "FT" else run["velocity_reference"]
    rows = keep & np.isfinite(ref).all(axis=1) & (np.linalg.norm(np.nan_to_num(ref), axis=1) > 0)
    if rows.sum() < 3:      # the controller was never active with a reference after the step
        return None
    free = run["meta"].get("free_length_m")
    return tension_deficit(run["t"][rows], run["force"][rows], run["grasp_position"][rows],
                           ctl, kp, f_star, f_ref=run["force_reference"][rows],
                           v_ref=run["velocity_reference"][rows],
                           free_length=None if free is None else float(free))


def _corr(a, b) -> float:
    """Pearson correlation of two series after a 1 s moving average (the slow components that
    Figures 4.8 and 4.10 compare)."""
    import numpy as np

    w = 500
    if len(a) <= 2 * w:
        return float("nan")
    k = np.ones(w) / w
    sa, sb = np.convolve(a, k, "valid"), np.convolve(b, k, "valid")
    if sa.std() == 0 or sb.std() == 0:
        return float("nan")
    return float(np.corrcoef(sa, sb)[0, 1])


def cleat_summary(run: dict) -> dict:
    """The cleat's force errors while FVT is active in phases 1 and 4 (Figure 4.12)."""
    import numpy as np

    f_star = float(run["force_magnitude_reference"][0])
    mag = np.linalg.norm(run["force"], axis=1)
    out = {"f_star_n": f_star, "duration_s": float(run["t"][-1]),
           "phase_bounds_s": [[e[0], e[1], e[2]] for e in run["events"]],
           "kp": float(run["meta"].get("kp", "nan")), "kd": float(run["meta"].get("kd", "nan")),
           "cleat_passes": json_value(run["meta"].get("cleat_passes", "[]")),
           "activated_at_s": float(run["meta"].get("activated_at_s", "nan"))}
    for i, name in enumerate(run["phases"]):
        in_phase = run["phase"] == i
        if in_phase.any():
            out[f"{name}_duration_s"] = float(in_phase.sum()) / _rate(run)
            out[f"{name}_peak_n"] = float(mag[in_phase].max())
        m = in_phase & run["active"]
        if m.any():
            e = mag[m] - f_star
            out[f"{name}_force_error_mean_n"] = float(e.mean())
            out[f"{name}_force_error_std_n"] = float(e.std())
            out[f"{name}_active_s"] = float(m.sum()) / _rate(run)
    return out


def _rate(run: dict) -> float:
    """The run's control rate (Hz): its metadata's, checked against its stamps when read
    (stages/dlo/logs.py: check_run_metadata), or the stamps' when it states none."""
    return float(run["rate_hz"])


def json_value(text: str, kind: type = list):
    """A JSON metadata field as ``kind`` (list or dict); empty when it is missing or not one."""
    import json

    try:
        out = json.loads(text)
    except (ValueError, TypeError):
        return kind()
    return out if isinstance(out, kind) else kind()


def expected_runs(controllers: list[str], dlos: list[str]) -> list[str]:
    """The post task's log names, as dlo.record@post writes them (controller x DLO)."""
    return [f"{c.lower()}-{d}" for c in controllers for d in dlos]


@stage("dlo.analysis", inputs=["dlo.record@post", "dlo.record@cleat"],
       params=["dlo.analysis", "dlo.post.controllers", "dlo.post.dlos"],
       outputs=["table41.json", "cleat.json", "figures.npz", "quarantined.json",
                "joint_limits.json"])
def analysis(ctx) -> None:
    """Table 4.1, the per-axis FT errors, the FVT internals and the figures' data."""
    import json

    import numpy as np

    a = ctx.params.table("dlo.analysis")
    runs, joints, quarantined = _read_post_runs(ctx, a)
    table, series = {}, {}
    for name, run in runs.items():
        table[name] = summarise(run, a["transient_s"])
        for k, v in _run_series(run, table[name]["controller"], a["figure_hz"]).items():
            series[f"{name}/{k}"] = v
        ctx.log.info("%s: |f| error %.3f +- %.3f N, rise time %.3f s", name,
                     table[name]["force_error_mean_n"], table[name]["force_error_std_n"],
                     table[name]["rise_time_95_s"])
    cleat, joints["cleat"] = _cleat(ctx, a, series)
    limits = _joint_limits(ctx, a, joints)
    (ctx.out / "joint_limits.json").write_text(json.dumps(limits, indent=2, sort_keys=True)
                                               + "\n")
    (ctx.out / "cleat.json").write_text(json.dumps(cleat, indent=2, sort_keys=True) + "\n")
    (ctx.out / "table41.json").write_text(json.dumps(table, indent=2, sort_keys=True) + "\n")
    (ctx.out / "quarantined.json").write_text(json.dumps(quarantined, indent=2) + "\n")
    with open(ctx.out / "figures.npz", "wb") as fh:
        np.savez(fh, **dict(sorted(series.items())))
    metrics = {f"{name}.{k}": v for name, row in table.items() for k, v in row.items()
               if isinstance(v, float)}
    metrics.update({f"cleat.{k}": v for k, v in cleat.items() if isinstance(v, float)})
    metrics.update({f"{name}.near_limit_fraction": row["any_fraction"]
                    for name, row in limits.items()})
    metrics["quarantined_runs"] = quarantined
    ctx.metrics(metrics)


def _read_post_runs(ctx, a: dict) -> tuple[dict, dict, list[dict]]:
    """Every post run dlo.post's controllers x DLOs expect, read and checked; a bad one fails
    the stage, or is quarantined (a reason without a path: an output must not hold one)."""
    from stages.dlo.logs import read_joint_states, read_run
    from stages.logs.reader import LogError

    folder = ctx.input("dlo.record@post", "dlo/post")
    expected = expected_runs(ctx.params["dlo.post.controllers"], ctx.params["dlo.post.dlos"])
    quarantined: list[dict] = []

    def bad(name: str, message: str, what: str) -> None:
        if a["on_bad_run"] != "quarantine":
            raise MFMError(f"dlo.analysis: {message} (set dlo.analysis.on_bad_run = "
                           f"\"quarantine\" to leave this run out of Table 4.1 instead)")
        ctx.log.warning("quarantined %s: %s", name, message)
        quarantined.append({"run": name, "reason": what})

    runs, joints = {}, {}
    for name in expected:
        path = folder / f"{name}.mcap"
        if not path.exists():
            what = (f"missing (dlo.post.controllers x dlo.post.dlos expect "
                    f"{', '.join(r + '.mcap' for r in expected)})")
            bad(name, f"{path}: {what}", what)
            continue
        try:
            runs[name] = read_run(path)
            joints[name] = read_joint_states(path)
        except LogError as e:
            runs.pop(name, None)
            bad(name, str(e), e.what)
    if not runs:
        raise MFMError(f"dlo.analysis: no usable controller log in {folder} (expected "
                       f"{', '.join(r + '.mcap' for r in expected)})")
    return runs, joints, quarantined


def _run_series(run: dict, controller: str, figure_hz: float) -> dict:
    """A run's figure data at figure_hz (and its first two seconds at full rate, Figure 4.11)."""
    import numpy as np

    from stages.dlo.analysis import offset_angle_deg

    step = max(1, int(round(_rate(run) / figure_hz)))
    f = run["force"]
    fig = {"t": run["t"][::step], "force_mag": np.linalg.norm(f, axis=1)[::step],
           "inv_cond": run["inverse_condition_number"][::step],
           "grasp": run["grasp_position"][::step]}
    if controller == "FT":
        fig["offset_deg"] = offset_angle_deg(f, run["force_reference"])[::step]
    else:
        fig["u_f"] = run["u_f"][::step]
        v_cmd = run["command_velocity"]
        fig["angle_force_command_deg"] = offset_angle_deg(f, v_cmd)[::step]
        fig["angle_desired_command_deg"] = offset_angle_deg(run["velocity_reference"],
                                                            v_cmd)[::step]
    first = run["t"] <= 2.0
    fig["step_t"] = run["t"][first]
    fig["step_force_mag"] = np.linalg.norm(f[first], axis=1)
    return {k: np.asarray(v, dtype=np.float64) for k, v in fig.items()}


def _cleat(ctx, a: dict, series: dict) -> tuple[dict, dict]:
    """The cleat's summary, its figure data (into ``series``) and the rope's passes at the end
    of each phase (simulated runs log its centreline); and its joint states."""
    import numpy as np

    from stages.dlo.analysis import cleat_passes, hitch_part, is_figure_eight
    from stages.dlo.logs import read_joint_states, read_run
    from stages.logs.reader import LogError

    cleat_path = ctx.input("dlo.record@cleat", "dlo/cleat") / "fvt-rope.mcap"
    if not cleat_path.exists():
        raise MFMError(f"dlo.analysis: {cleat_path} is missing (the cleat task's FVT run)")
    try:
        crun = read_run(cleat_path)
        js = read_joint_states(cleat_path)
    except LogError as e:  # the task's only run: nothing to report without it, in any mode
        raise MFMError(f"dlo.analysis: {e} (the cleat task has this one run, so it cannot be "
                       f"quarantined)") from None
    cleat = cleat_summary(crun)
    step = max(1, int(round(_rate(crun) / a["figure_hz"])))
    series["cleat/t"] = crun["t"][::step]
    series["cleat/force_mag"] = np.linalg.norm(crun["force"], axis=1)[::step]
    series["cleat/phase"] = crun["phase"][::step].astype(np.float64)
    series["cleat/active"] = crun["active"][::step].astype(np.float64)
    geo = json_value(crun["meta"].get("cleat_geometry", "{}"), dict)
    ends = {e[1]: e[0] for e in crun["events"] if e[2] == "end"}
    shapes = crun["shapes"]
    if shapes and geo:
        cleat["geometry"] = geo
        cleat["passes_after"] = {}
        for ph in crun["phases"]:
            if ph not in ends:
                continue
            t_end, pts = min(shapes, key=lambda s: abs(s[0] - ends[ph]))
            grasp = crun["grasp_position"][int(np.argmin(np.abs(crun["t"] - t_end)))]
            pts = hitch_part(pts, grasp)
            series[f"cleat/shape/{ph}"] = np.asarray(pts, np.float64)
            cleat["passes_after"][ph] = cleat_passes(pts, geo)
        # the outcome, from the log (the run's metadata says the same, as recorded)
        cleat["cleat_passes"] = cleat["passes_after"].get(crun["phases"][-1], [])
        cleat["figure_eight"] = is_figure_eight(cleat["cleat_passes"])
    return cleat, js


def _joint_limits(ctx, a: dict, joints: dict) -> dict:
    """How close the arm came to its joint limits, per run (a joint on its limit sends every
    limit impulse to the wrist sensor, and its motion is not the controller's)."""
    import math

    import numpy as np

    from stages.dlo.analysis import near_limits
    from stages.robot.wam import LIMITS

    margin = math.radians(a["limit_margin_deg"])
    limits = {name: {"margin_deg": a["limit_margin_deg"], **near_limits(
        js["position"], np.asarray(LIMITS, float), margin)} for name, js in joints.items()}
    for name, row in limits.items():
        row["closest_deg"] = [math.degrees(x) for x in row.pop("closest_rad")]
        ctx.log.info("%s: a joint within %.1f deg of a limit in %.1f %% of the steps", name,
                     a["limit_margin_deg"], 100 * row["any_fraction"])
    return limits
