"""The dissertation's figures, regenerated from the stages' outputs (matplotlib, Agg).

Deterministic PNGs: a fixed font (DejaVu Sans, shipped with matplotlib), fixed size and dpi, no
Software/date metadata, so the same data give the same bytes and `mfm verify report` holds.
Each function takes plain arrays and a path and returns the path.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def resolution(dpi: int):
    """The figures' resolution (params report.figure_dpi) for the ``with`` block that draws
    them: matplotlib's savefig.dpi, scoped, not a module global."""
    _plt()
    import matplotlib

    return matplotlib.rc_context({"savefig.dpi": int(dpi)})


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.family": "DejaVu Sans", "font.size": 9, "axes.grid": True,
                         "grid.alpha": 0.3, "svg.hashsalt": "mfm", "path.simplify": False})
    return plt


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})        # at the block's resolution()
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def sector_errors(rates: np.ndarray, path: Path, title: str) -> Path:
    """Figure 2.2b: the error rate of each 30-degree sector at 500 ms, as a polar map."""
    plt = _plt()
    fig = plt.figure(figsize=(4.2, 4.2))
    ax = fig.add_subplot(projection="polar")
    n = len(rates)
    centres = (np.arange(n) + 0.5) * 2 * np.pi / n
    bars = ax.bar(centres, np.ones(n), width=2 * np.pi / n, bottom=0.0,
                  color=plt.cm.Reds(np.clip(rates / max(0.3, rates.max()), 0, 1)),
                  edgecolor="k", linewidth=0.5)
    for c, r, b in zip(centres, rates, bars, strict=True):
        ax.text(c, 0.65, f"{100 * r:.0f}%", ha="center", va="center", fontsize=8)
        b.set_alpha(0.9)
    ax.set_yticks([])
    ax.set_title(title)
    return _save(fig, path)


def hmm_curves(time_s: np.ndarray, error: np.ndarray, traces: np.ndarray, path: Path) -> Path:
    """The HMM error rate over the perturbation and the log-likelihood traces (sector 1's
    trials under each of the 12 models)."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(8.5, 3.2))
    axes[0].plot(time_s, 100 * error, "b-")
    axes[0].set_xlabel("time into the perturbation (s)")
    axes[0].set_ylabel("error rate (%)")
    axes[0].set_title("HMM error rate over time (5 folds)")
    k = traces.shape[2]
    t = np.arange(1, k + 1) * 0.01
    for m in range(traces.shape[1]):
        axes[1].plot(t, traces[0, m], lw=2.0 if m == 0 else 0.8,
                     label="sector 1 model" if m == 0 else None)
    axes[1].set_xlabel("time (s)")
    axes[1].set_ylabel("mean window log-likelihood")
    axes[1].set_title("trials of sector 1 under the 12 models")
    axes[1].legend(loc="lower right", fontsize=7)
    return _save(fig, path)


def beta_curve(betas: list[float], latency: list[float], decided: list[float],
               accuracy: list[float], beta_pub: float, latency_pub: float, path: Path) -> Path:
    """The beta rule's trade-off: latency, decided fraction and accuracy against beta."""
    plt = _plt()
    x = np.maximum(np.asarray(betas, float), 0.5)  # beta = 0 drawn at the left edge
    fig, axes = plt.subplots(1, 2, figsize=(8.5, 3.2))
    axes[0].semilogx(x, latency, "bo-", label="ours (median)")
    axes[0].semilogx([beta_pub], [latency_pub], "r*", ms=12, label="dissertation's demo")
    axes[0].set_xlabel("beta")
    axes[0].set_ylabel("decision latency (s)")
    axes[0].legend(loc="upper left", fontsize=7)
    axes[1].semilogx(x, 100 * np.asarray(decided, float), "ks-", label="decided")
    axes[1].semilogx(x, 100 * np.asarray(accuracy, float), "g^-", label="accuracy of decisions")
    axes[1].set_xlabel("beta")
    axes[1].set_ylabel("%")
    axes[1].set_ylim(0, 102)
    axes[1].legend(loc="lower left", fontsize=7)
    return _save(fig, path)


def tactile_images(images: list[np.ndarray], labels: list[str], path: Path) -> Path:
    """Figures 3.2/3.3: tactile images (20 x 20) and one interpolated surface."""
    plt = _plt()
    n = len(images)
    fig = plt.figure(figsize=(2.2 * (n + 1.4), 2.6))
    vmax = max(float(np.abs(im).max()) for im in images) or 1.0
    for i, (im, lab) in enumerate(zip(images, labels, strict=True)):
        ax = fig.add_subplot(1, n + 1, i + 1)
        ax.imshow(im, cmap="viridis", vmin=-vmax, vmax=vmax, origin="lower")
        ax.set_title(lab, fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.grid(False)
    ax = fig.add_subplot(1, n + 1, n + 1, projection="3d")
    yy, xx = np.mgrid[0: images[0].shape[0], 0: images[0].shape[1]]
    ax.plot_surface(xx, yy, images[0], cmap="viridis", linewidth=0, antialiased=False)
    ax.set_title("interpolated surface", fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])
    return _save(fig, path)


def loss_curves(train: dict, test: dict, path: Path) -> Path:
    """Figure 3.4: training-batch MSE per iteration and test MSE per epoch, per fold."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(8.5, 3.0))
    for fold, (it, mse) in sorted(train.items()):
        axes[0].plot(it, mse, lw=0.6, label=f"fold {fold}")
    for fold, (ep, mse) in sorted(test.items()):
        axes[1].plot(ep, mse, "o-", ms=3, label=f"fold {fold}")
    axes[0].set_xlabel("iteration")
    axes[0].set_ylabel("training batch MSE")
    axes[0].set_yscale("log")
    axes[1].set_xlabel("epoch")
    axes[1].set_ylabel("test MSE")
    axes[1].legend(fontsize=7)
    return _save(fig, path)


def by_direction(curves: dict[str, dict[int, tuple[np.ndarray, np.ndarray]]], path: Path,
                 xlabel: str, ylabel: str, title: str, percent: bool = False,
                 xlim: tuple[float, float] | None = None) -> Path:
    """Figures 3.5a/3.5b: one colour per model, folds thin, the average (fold -1) thick."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.6, 3.4))
    colours = {"cnn": "tab:blue", "icra19": "tab:red", "retrained": "tab:orange",
               "mve": "tab:green", "linear": "tab:gray"}
    scale = 100.0 if percent else 1.0
    for model, folds in curves.items():
        c = colours.get(model, "k")
        for fold, (x, y) in sorted(folds.items()):
            if fold == -1:
                ax.plot(x, scale * y, color=c, lw=2.2, label=model)
            else:
                ax.plot(x, scale * y, color=c, lw=0.6, alpha=0.6)
    if xlim is not None:
        ax.set_xlim(*xlim)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    return _save(fig, path)


def nyquist(w: np.ndarray, curves: dict[str, np.ndarray], bound: float, path: Path) -> Path:
    """Figure 4.6: Re/Im of H(jw) for PD and PID with the vertical line Re = -1/k_max."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(8.5, 3.4))
    colours = {"PD": "tab:blue", "PID": "tab:green"}
    for name, h in curves.items():
        axes[0].plot(h.real, h.imag, color=colours.get(name, "k"), label=name)
        axes[1].semilogx(w, h.real, color=colours.get(name, "k"), label=name)
    for ax in axes:
        ax.axvline(bound, color="tab:red", ls="--", label="-1/k_max") if ax is axes[0] else \
            ax.axhline(bound, color="tab:red", ls="--", label="-1/k_max")
        ax.legend(fontsize=8)
    lim = 50 * abs(bound)
    axes[0].set_xlim(-lim, lim)
    axes[0].set_ylim(-lim, lim)
    axes[0].set_xlabel("Re H(jw)")
    axes[0].set_ylabel("Im H(jw)")
    axes[0].set_title("Nyquist, near the origin (J1)")
    axes[1].set_ylim(-lim, lim)
    axes[1].set_xlabel("w (rad/s)")
    axes[1].set_ylabel("Re H(jw)")
    axes[1].set_title("circle criterion: Re H > -1/k_max")
    return _save(fig, path)


def twin_series(t: dict[str, np.ndarray], left: dict[str, np.ndarray], right: dict[str, np.ndarray],
                left_label: str, right_label: str, title: str, path: Path,
                hline: float | None = None) -> Path:
    """Two quantities over time on twin axes (Figures 4.8, 4.10): runs solid/dotted."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.0, 3.2))
    ax2 = ax.twinx()
    styles = ["-", ":"]
    for i, name in enumerate(left):
        ax.plot(t[name], left[name], color="tab:blue", ls=styles[i % 2], lw=0.9, label=name)
        if name in right:
            ax2.plot(t[name], right[name], color="tab:red", ls=styles[i % 2], lw=0.9)
    if hline is not None:
        ax.axhline(hline, color="tab:green", ls="--", lw=1.0)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(left_label, color="tab:blue")
    ax2.set_ylabel(right_label, color="tab:red")
    ax2.grid(False)
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=7)
    return _save(fig, path)


def fvt_internals(t: np.ndarray, u_f: np.ndarray, a_fc: np.ndarray, a_dc: np.ndarray,
                  path: Path, title: str) -> Path:
    """Figure 4.9: u_f; angle(f_hat, x_hat) and angle(x_hat*, x_hat)."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(7.0, 4.2), sharex=True)
    axes[0].plot(t, u_f, "b-", lw=0.8)
    axes[0].set_ylabel("u_f")
    axes[0].set_title(title)
    axes[1].plot(t, a_fc, color="tab:blue", lw=0.8, label="angle(f_hat, x_hat)")
    axes[1].plot(t, a_dc, color="tab:red", lw=0.8, label="angle(x_hat*, x_hat)")
    axes[1].set_ylabel("deg")
    axes[1].set_xlabel("time (s)")
    axes[1].legend(fontsize=7)
    return _save(fig, path)


def step_responses(curves: dict[str, tuple[np.ndarray, np.ndarray]], f_star: float,
                   path: Path) -> Path:
    """Figure 4.11: the force-magnitude step at the start of each post run."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.0, 3.4))
    for name, (t, f) in curves.items():
        c = "tab:red" if name.startswith("ft") else "tab:blue"
        ls = ":" if "fishing" in name else "-"
        ax.plot(t, f, color=c, ls=ls, lw=1.1, label=name)
    ax.axhline(f_star, color="tab:green", ls="--", lw=1.0)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|f| (N)")
    ax.legend(fontsize=8)
    return _save(fig, path)


def cleat_phases(t: np.ndarray, f: np.ndarray, bounds: list[float], f_star: float,
                 path: Path) -> Path:
    """Figure 4.12: the force magnitude through the cleat task's phases."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.0, 3.2))
    ax.plot(t, f, "b-", lw=0.8)
    ax.axhline(f_star, color="tab:green", ls="--", lw=1.0)
    for b in bounds:
        ax.axvline(b, color="tab:red", ls=":", lw=1.0)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|f| (N)")
    ax.set_title("cleat task (FVT active in phases 1 and 4)")
    return _save(fig, path)


def cleat_shapes(shapes: dict[str, np.ndarray], geometry: dict, passes: dict,
                 path: Path) -> Path:
    """The rope's centreline (tie-off to hand) at the end of each cleat phase, seen from the
    robot (world +y to the left): the bar and the stem as rectangles, the rope blue where it
    lies in front of the bar's axis and orange behind it. ``geometry``: the run's
    ``cleat_geometry`` record (docs/raw-logs.md)."""
    plt = _plt()
    yc, zc = geometry["centre_yz"]
    rb, length, bar_x = geometry["bar_radius"], geometry["length"], geometry["bar_x"]
    stem_h, stem_w = geometry["stem_height"], geometry["stem_width"]
    names = sorted(shapes)
    fig, axes = plt.subplots(1, len(names), figsize=(2.4 * len(names), 3.4), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        pts = shapes[name]
        ax.add_patch(plt.Rectangle((-yc - rb, zc - length / 2), 2 * rb, length, color="0.8"))
        ax.add_patch(plt.Rectangle((-yc - stem_w / 2, zc - stem_h / 2), stem_w, stem_h,
                                   color="0.45"))
        back = pts[:, 0] > bar_x

        def grown(m: np.ndarray) -> np.ndarray:      # with its neighbours: no gap at a change
            g = m.copy()
            g[:-1] |= m[1:]
            g[1:] |= m[:-1]
            return g

        behind = np.where(grown(back), pts[:, 2], np.nan)
        front = np.where(grown(~back), pts[:, 2], np.nan)
        ax.plot(-pts[:, 1], front, "-", color="tab:blue", lw=1.4)
        ax.plot(-pts[:, 1], behind, "-", color="tab:orange", lw=1.4)
        ax.plot(-pts[0, 1], pts[0, 2], "ko", ms=3)
        ax.plot(-pts[-1, 1], pts[-1, 2], "rx", ms=5)
        seq = passes.get(name, [])
        ax.set_title(name + ("\n" + " ".join(seq) if seq else ""), fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlabel("-y (m)", fontsize=7)
        ax.tick_params(labelsize=6)
    axes[0][0].set_ylabel("z (m)", fontsize=7)
    return _save(fig, path)


def histogram_pair(a: np.ndarray, b: np.ndarray, labels: tuple[str, str], xlabel: str,
                   path: Path, bins: int = 36) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.6, 3.0))
    edges = np.linspace(-180, 180, bins + 1)
    ax.hist(a, bins=edges, alpha=0.5, label=labels[0])
    ax.hist(b, bins=edges, alpha=0.7, label=labels[1])
    ax.set_xlabel(xlabel)
    ax.set_ylabel("trials")
    ax.legend(fontsize=8)
    return _save(fig, path)


def scatter(x: np.ndarray, y: np.ndarray, xlabel: str, ylabel: str, title: str,
            path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.0, 3.2))
    ax.plot(x, y, ".", ms=3)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    return _save(fig, path)


def raw_signals(t: np.ndarray, electrodes: np.ndarray, path: Path, title: str) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.0, 3.0))
    for e in range(electrodes.shape[1]):
        ax.plot(t, electrodes[:, e], lw=0.6)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("electrode counts")
    ax.set_title(title)
    return _save(fig, path)
