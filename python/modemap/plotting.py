"""Figures of the map (matplotlib, Agg): coverage (paper Fig. 5) and closed-loop phase plots (Fig. 6).

For n = 2 the regions are drawn as they are; for n > 2, a 2-D slice through ``at`` (default 0)
in the coordinates ``dims``.
"""
from __future__ import annotations

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def polygon_2d(D, d, dims=(0, 1), at=None):
    """Vertices (counter-clockwise) of the slice {y in R^2 | D x <= d, x_dims = y, x_rest = at},
    or None if the slice is empty or flat."""
    from scipy.spatial import ConvexHull, HalfspaceIntersection

    from .polytope import Polytope

    D = np.asarray(D, float)
    d = np.asarray(d, float)
    n = D.shape[1]
    dims = list(dims)
    rest = [k for k in range(n) if k not in dims]
    x_rest = np.zeros(len(rest)) if at is None else np.asarray(at, float)[rest]
    A2 = D[:, dims]
    b2 = d - D[:, rest] @ x_rest if rest else d
    center, r = Polytope(A2, b2).chebyshev()
    if center is None or r <= 1e-12:
        return None
    hs = HalfspaceIntersection(np.hstack([A2, -b2[:, None]]), center)
    pts = hs.intersections
    hull = ConvexHull(pts)
    return pts[hull.vertices]


def plot_regions(ax, regions, dims=(0, 1), at=None, colors=None, alpha=0.35, edge=True,
                 labels=None):
    """Draw each (D, d) region's slice; returns how many were drawn."""
    import matplotlib.pyplot as plt

    cmap = plt.get_cmap("tab20")
    drawn = 0
    for k, (D, d) in enumerate(regions):
        V = polygon_2d(D, d, dims, at)
        if V is None:
            continue
        c = cmap(k % 20) if colors is None else colors[k]
        ax.fill(V[:, 0], V[:, 1], color=c, alpha=alpha, lw=0)
        if edge:
            ax.plot(np.r_[V[:, 0], V[0, 0]], np.r_[V[:, 1], V[0, 1]], color=c, lw=0.8)
        if labels is not None:
            cx, cy = V.mean(axis=0)
            ax.text(cx, cy, labels[k], fontsize=6, ha="center", va="center")
        drawn += 1
    return drawn


def plot_coverage(mmap, path, dims=(0, 1), at=None, title=None, label_sequences=False) -> dict:
    """The inner approximations of the map (paper Fig. 5 top). Returns what was drawn."""
    plt = _pyplot()
    prob = mmap.problem
    if prob.n < 2:
        raise ValueError("plot coverage needs a state of dimension >= 2")
    dims = tuple(int(i) for i in dims)
    if len(dims) != 2 or dims[0] == dims[1] or not all(0 <= i < prob.n for i in dims):
        raise ValueError(f"--dims must be two different coordinates in 1..{prob.n}")
    fig, ax = plt.subplots(figsize=(6, 4.5))
    regions = [(s.region.A, s.region.b) for s in mmap.sequences]
    labels = ([" ".join(str(i + 1) for i in s.z) for s in mmap.sequences]
              if label_sequences else None)
    drawn = plot_regions(ax, regions, dims, at, labels=labels)
    if prob.sample_box is not None:
        lo, hi = prob.sample_box
        ax.set_xlim(lo[dims[0]], hi[dims[0]])
        ax.set_ylim(lo[dims[1]], hi[dims[1]])
    ax.set_xlabel(f"x{dims[0] + 1}")
    ax.set_ylabel(f"x{dims[1] + 1}")
    sl = "" if prob.n == 2 else " (slice)"
    ax.set_title(title or f"{prob.name}: {len(mmap.sequences)} mode sequences{sl}")
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return {"path": str(path), "sequences": len(mmap.sequences), "drawn": drawn,
            "dims": [i + 1 for i in dims]}


def plot_phase_trajectories(path, runs, title="", xlabel="x1", ylabel="x2", regions=None):
    """Fig. 6-like: ``runs`` = list of (label, color, list of (T, 2) arrays, linewidth)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    if regions:
        plot_regions(ax, regions, alpha=0.12, edge=False, colors=["0.6"] * len(regions))
    for label, color, trajs, lw in runs:
        for k, X in enumerate(trajs):
            ax.plot(X[:, 0], X[:, 1], color=color, lw=lw, label=label if k == 0 else None)
            ax.plot(X[0, 0], X[0, 1], "o", color=color, ms=2.5)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)
def plot_log(log, png, title: str = "", period_s: float = 0.01,
             mode_names=None) -> str:
    """PNG of state, input and mode against time; pushes as dashed lines, fallback steps marked."""
    from .lcm_loop.logs import trajectory

    plt = _pyplot()
    steps, X, U, modes, pushed, sources, _ = trajectory(log)
    t = steps * period_s
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True, constrained_layout=True)
    for i in range(X.shape[1]):
        ax[0].plot(t, X[:, i], label=f"x{i + 1}")
    ax[0].set_ylabel("state")
    for i in range(U.shape[1]):
        ax[1].step(t, U[:, i], where="post", label=f"u{i + 1}")
    fb = sources > 0
    if fb.any():
        ax[1].plot(t[fb], U[fb, 0], "rx", label="fallback")
    ax[1].set_ylabel("input")
    ax[2].step(t, np.where(modes >= 0, modes + 1, np.nan), where="post", color="k")
    ax[2].set_ylabel("mode")
    nm = int(np.nanmax(np.r_[modes, 0])) + 1
    ax[2].set_yticks(range(1, nm + 1))
    if mode_names:
        ax[2].set_yticks(range(1, len(mode_names) + 1))
        ax[2].set_yticklabels([f"{i + 1} {n}" for i, n in enumerate(mode_names)])
    ax[2].set_xlabel("time [s]")
    for a in ax:
        for tp in t[pushed]:
            a.axvline(tp, color="tab:red", ls="--", lw=1)
        a.grid(alpha=0.3)
    ax[0].legend(loc="upper right")
    ax[1].legend(loc="upper right")
    if title:
        ax[0].set_title(title)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return str(png)


