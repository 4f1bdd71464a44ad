"""Sections beside the chapters: a lab's real presses (only when there are any) and the
simulators' own checks."""

from __future__ import annotations

from pathlib import Path

from stages.report.model import (
    Report,
    Table,
    fmt,
    read_json,
    read_table,
)


def presses(ctx, rep: Report) -> None:
    """A lab's real presses (mfm ingest): only when there are any."""
    res = read_json(ctx.input("tactile.presses", "results.json"))
    if not res["recordings"] and "note" not in res:
        return
    body = rep.section("Real presses: the ICRA 2019 network against a force/torque reference")
    body.append(("text", "Each press recording ingested from a lab (docs/ingest.md): every frame "
                 "of a contact tared by the no-contact window before it where the evidence says "
                 "it is one, else by the finger's no-contact recording and the sensor's rest "
                 "(its own zero unless a rest was stated); the rotation between the reference "
                 "sensor's frame and the BioTac's fitted on one half of the frames (every other "
                 "contact, or the first half in time when the contacts are few) and the errors "
                 "measured on the other, for both sign conventions of the reference; the "
                 "convention used is the better fit by a margin. Beside the network, the fitting "
                 "half's mean direction for every test frame (the simplest baseline)."))
    if "note" in res:
        body.append(("text", res["note"]))
    numbers = rep.numbers.setdefault("presses", {})
    for rec in res["recordings"]:
        t = Table(f"presses_{rec['file'].removesuffix('.mcap')}",
                  f"{rec['file']} ({rec['source']}; {rec['contacts']} contacts; the mapping "
                  f"states the reference's sign as '{rec['ft_sign_stated']}'; absent fields: "
                  f"{rec.get('absent_fields', 'none')})",
                  ["finger", "sign", "contacts fit / test", "frames test",
                   "median error (deg)", "90th pct (deg)", "mean direction, median (deg)",
                   "|F| ratio, median", "fit median (deg)"])
        notes = []
        for finger, r in rec["fingers"].items():
            numbers.setdefault(rec["file"], {})[finger] = r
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
