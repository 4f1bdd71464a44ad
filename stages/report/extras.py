"""Sections beside the chapters: presses against a force/torque reference (simulated, and a
lab's when there are any) and the simulators' own checks."""

from __future__ import annotations

from pathlib import Path

from stages.report.model import (
    Report,
    Table,
    fmt,
    read_json,
    read_table,
)


def _real_range(r: tuple[float, float]) -> str:
    lo, hi = r
    if lo == -float("inf"):
        return f"at most {hi:g}"
    return f"about {lo:g}" if lo == hi else f"{lo:g} to {hi:g}"


def sensor_table(sims: list[dict], labs: list[dict]) -> Table:
    """Every figure of docs/sources.md, BioTac 3 on the simulated fingers (and a lab's), beside
    the real fingers' and whether each simulated finger lies within x1.5 of them."""
    from stages.tactile.sensor_stats import FACTOR, LABELS, REAL, within

    cols = [(f"sim {f}", r["fingers"][f]["sensor"]) for r in sims for f in r["fingers"]]
    cols += [(f"{r['file']} {f}", r["fingers"][f]["sensor"]) for r in labs
             for f in r["fingers"]]
    n_sim = sum(len(r["fingers"]) for r in sims)
    t = Table("presses_sensor", "The BioTac's figures on calibration presses: the real fingers "
              "(docs/sources.md, BioTac 3), the simulated ones (tactile.record_presses)"
              + (" and the lab's" if labs else "") + f"; 'within' = every simulated finger "
              f"inside x{FACTOR:g} of the real range",
              ["figure", "real fingers", *[c for c, _ in cols], "within"])
    for k, label in LABELS.items():
        vals = [s.get(k) for _, s in cols]
        ok = all(v is not None and within(v, REAL[k]) for v in vals[:n_sim])
        t.add(label, _real_range(REAL[k]),
              *[fmt(v, 2 if abs(v or 0) < 10 else 0) for v in vals], "yes" if ok else "no")
    t.add("frames used (on the tip, by Lin's contact point)", "mostly on the pad",
          *[f"{s['frames']} ({fmt(s['tip_fraction'], 2, pct=True)})" for _, s in cols], "")
    return t


def network_table(rep: Report, sims: list[dict]) -> Table:
    """The pretrained network on the simulated presses, overall and by where they landed,
    beside its figures on real presses."""
    from stages.tactile.sensor_stats import REAL_NETWORK

    t = Table("presses_network", "The pretrained ICRA 2019 network on the simulated presses "
              "(median 3-D direction error on the test half, degrees; the fitting half's mean "
              "direction as the baseline), beside real presses "
              "(docs/sources.md, BioTac 3)",
              ["finger", "sign used", "frames test", "median", "pad", "tip", "mean direction",
               "|F| ratio", "|F| ratio pad / tip"])
    t.add("real fingers", "-", "-", _real_range(REAL_NETWORK["median_deg"]), "-", "-",
          _real_range(REAL_NETWORK["baseline_median_deg"]), "-", "-")
    numbers = rep.numbers.setdefault("presses_simulated", {})
    for rec in sims:
        for finger, r in rec["fingers"].items():
            numbers[finger] = {k: v for k, v in r.items() if k not in ("conventions", "tares")}
            if "median_deg" not in r:
                t.add(finger, "-", str(r.get("frames_test", 0)), r.get("note", "-"), "-", "-",
                      "-", "-", "-")
                continue
            site = r.get("by_site", {})
            pad, tip = site.get("pad", {}), site.get("tip", {})
            t.add(finger, r["sign_used"], str(r["frames_test"]), fmt(r["median_deg"], 1),
                  fmt(pad.get("median_deg"), 1) + f" ({pad.get('frames', 0)})",
                  fmt(tip.get("median_deg"), 1) + f" ({tip.get('frames', 0)})",
                  fmt(r["baseline_mean_direction_median_deg"], 1),
                  fmt(r["magnitude_ratio_median"], 2),
                  f"{fmt(pad.get('magnitude_ratio_median'), 2)} / "
                  f"{fmt(tip.get('magnitude_ratio_median'), 2)}")
    return t


def presses(ctx, rep: Report) -> None:
    """Presses against a force/torque reference: the simulated ones always, a lab's when it
    ingested any (mfm ingest)."""
    res = read_json(ctx.input("tactile.presses", "results.json"))
    sims, labs = res.get("simulated", []), res["recordings"]
    body = rep.section("Presses against a force/torque reference: the simulated BioTac beside "
                       "real ones")
    body.append(("text", "Calibration presses as a lab makes them: each finger pressed by hand "
                 "onto a plate on a force/torque sensor, mostly over the pad, with some shear in "
                 "every direction, held and released, with a separate no-contact recording "
                 "(tactile.record_presses, docs/biotac-model.md), and any press recording a lab "
                 "ingested (docs/ingest.md). Every one is read by the same rule: each contact "
                 "tared by the no-contact window before it where the evidence says it is one, "
                 "else by the finger's no-contact recording and the sensor's rest; the rotation "
                 "between the reference sensor's frame and the BioTac's fitted on one half of "
                 "the frames (every other contact, or the first half in time when the contacts "
                 "are few) and the errors measured on the other, for both sign conventions of "
                 "the reference, the convention used being the better fit by a margin. Beside "
                 "the network, the fitting half's mean direction for every test frame (the "
                 "simplest baseline)."))
    if "note" in res:
        body.append(("text", res["note"]))
    body.append(("table", sensor_table(sims, labs)))
    rep.numbers["presses_sensor"] = {
        f"sim {f}": r["fingers"][f]["sensor"] for r in sims for f in r["fingers"]}
    if sims and any("median_deg" in x for r in sims for x in r["fingers"].values()):
        body.append(("table", network_table(rep, sims)))
    for rec in labs:
        t = Table(f"presses_{rec['file'].removesuffix('.mcap')}",
                  f"A lab's presses: {rec['file']} ({rec['source']}; {rec['contacts']} contacts; "
                  f"the mapping states the reference's sign as '{rec['ft_sign_stated']}'; "
                  f"absent fields: {rec.get('absent_fields', 'none')})",
                  ["finger", "sign", "contacts fit / test", "frames test",
                   "median error (deg)", "90th pct (deg)", "mean direction, median (deg)",
                   "|F| ratio, median", "fit median (deg)"])
        notes = []
        for finger, r in rec["fingers"].items():
            rep.numbers.setdefault("presses", {}).setdefault(rec["file"], {})[finger] = r
            if "conventions" not in r:
                t.add(finger, "-", f"{r.get('contacts_fit', 0)} / {r.get('contacts_test', 0)}",
                      str(r.get("frames_test", 0)), r.get("note", "-"), "-", "-", "-", "-")
                continue
            used = r.get("used", r["better_fit"])
            for conv, c in r["conventions"].items():
                mark = (" (used, better fit)" if conv == used == r["better_fit"] else
                        " (used)" if conv == used else " (better fit)"
                        if conv == r["better_fit"] else "")
                t.add(finger, conv.replace("_", " ") + mark,
                      f"{r['contacts_fit']} / {r['contacts_test']}", str(r["frames_test"]),
                      fmt(c["median_deg"], 1), fmt(c["p90_deg"], 1),
                      fmt(c["baseline_mean_direction_median_deg"], 1),
                      fmt(c["magnitude_ratio_median"], 2), fmt(c["fit_median_deg"], 1))
            if "split" in r:
                tares = ", ".join(sorted({x["tare"] for x in r.get("tares", [])}))
                notes.append(f"{finger}: split {r['split']}; gate {r['gate']}; tare {tares}"
                             + "".join(f"; {n}" for n in r.get("notes", []) + r.get("warnings",
                                                                                    [])))
        body.append(("table", t))
        if notes:
            body.append(("text", " ".join(notes)))


def simulator_checks(ctx, rep: Report, out: Path) -> None:
    import numpy as np

    from stages.report import figures

    body = rep.section("The simulators' own checks")
    lab = read_table(ctx.input("tactile.labels@ch3", "labels.parquet"))
    sel = read_table(ctx.input("tactile.undersample@ch3", "selection.parquet"))
    err = np.degrees(np.asarray(lab["actual_minus_commanded"], float))
    figures.scatter(np.degrees(np.asarray(lab["commanded_angle"])) % 360, err,
                    "commanded angle (deg)", "actual - commanded (deg)",
                    "Arm compliance: measured vs commanded perturbation direction",
                    out / "figures" / "sim_commanded_vs_actual.png")
    wrap = lambda a: (np.degrees(np.asarray(a, float)) + 180) % 360 - 180  # noqa: E731
    figures.histogram_pair(wrap(lab["label_angle"]), wrap(sel["label_angle"]),
                           ("all trials", "undersampled"), "label angle (deg)",
                           out / "figures" / "sim_undersampling.png")
    trials = read_table(ctx.input("tactile.trials@ch3", "trials.parquet"))
    el = np.load(ctx.input("tactile.trials@ch3", "electrodes.npy"), mmap_mode="r")
    n0 = int(np.asarray(trials["frames"])[0])
    figures.raw_signals(np.arange(n0) * 0.01, np.asarray(el[:n0, 0, :], float),
                        out / "figures" / "sim_raw_biotac.png",
                        "A raw trial: the 19 electrodes of the left BioTac")
    t = Table("sim", "Simulator diagnostics", ["quantity", "value", "reading"])
    t.add("commanded vs measured direction, std (deg)", f"{err.std():.1f}",
          "the arm's compliance bends the perturbation")
    t.add("trials: all / undersampled", f"{len(err)} / {len(sel['label_angle'])}", "")
    rep.numbers["simulator"] = {"angle_error_std_deg": float(err.std()),
                                "trials": len(err), "undersampled": len(sel["label_angle"])}
    body.append(("table", t))
    for name, cap in (("sim_commanded_vs_actual.png", "Commanded vs measured perturbation "
                       "direction (tactile testbed)."),
                      ("sim_undersampling.png", "Label angles before and after undersampling."),
                      ("sim_raw_biotac.png", "A sample of raw BioTac signals.")):
        body.append(("figure", name, cap))
