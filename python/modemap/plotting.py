"""Figures of the map (matplotlib, Agg): coverage (paper Fig. 5) and closed-loop phase plots (Fig. 6).

For n = 2 the regions are drawn as they are; for n > 2, a 2-D slice through ``at`` (default 0)
in the coordinates ``dims``. A vertex-form region (format version 2: conv(vertices), no facets
stored) is drawn through ``region_halfspaces``: the hull of its vertices in 2-D, its slice traced
by support LPs for n > 2.
"""
from __future__ import annotations

from pathlib import Path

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
    # rows flat in the slice's plane (e.g. a face of a parametric map's Theta at the slice's
    # theta): each holds everywhere on it or nowhere (within the readers' tolerance)
    scale = np.maximum(np.linalg.norm(D, axis=1), 1e-300)
    flat = np.linalg.norm(A2, axis=1) <= 1e-12 * scale
    if np.any(b2[flat] < -1e-9 * scale[flat]):
        return None
    A2, b2 = A2[~flat], b2[~flat]
    if not len(b2):
        return None
    center, r = Polytope(A2, b2).chebyshev()
    if center is None or r <= 1e-12:
        return None
    hs = HalfspaceIntersection(np.hstack([A2, -b2[:, None]]), center)
    pts = hs.intersections
    hull = ConvexHull(pts)
    return pts[hull.vertices]


def plot_regions(ax, regions, dims=(0, 1), at=None, colors=None, alpha=0.35, edge=True,
                 labels=None):
    """Draw each (D, d) region's slice (None entries are skipped; map_regions gives the list of
    a map of either region form); returns how many were drawn."""
    import matplotlib.pyplot as plt

    cmap = plt.get_cmap("tab20")
    drawn = 0
    for k, reg in enumerate(regions):
        if reg is None:  # a vertex-form region without a slice here
            continue
        V = polygon_2d(*reg, dims, at)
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


# Names, units and mode strings ------------------------------------------------------------
def coordinate_names(system, metadata=None):
    """(state names, input names) with units, e.g. ("q [rad]", ..): the system's ``state_names`` /
    ``input_names``, else the map metadata's, else those of the built-in system of that name,
    else x1.., u1.."""
    out = []
    for attr, dim, prefix in (("state_names", system.n, "x"), ("input_names", system.m, "u")):
        names = getattr(system, attr, None) or (metadata or {}).get(attr)
        if not names:
            from .systems import BUILTIN

            if system.name in BUILTIN:
                import importlib

                names = getattr(importlib.import_module(f"modemap.systems.{system.name}"),
                                attr.upper(), None)
        if not names or len(names) != dim:
            names = [f"{prefix}{i + 1}" for i in range(dim)]
        out.append(list(names))
    return out[0], out[1]


def mode_string(z) -> str:
    """A mode sequence (0-based modes) as the CLI writes it, 1-based and run-length encoded:
    (1, 1, 0, 0, 0) -> "2x2 1x3"."""
    runs = []
    for i in z:
        if runs and runs[-1][0] == i:
            runs[-1][1] += 1
        else:
            runs.append([i, 1])
    return " ".join(f"{i + 1}x{k}" for i, k in runs)


def domain_polygon(mode, dims=(0, 1), at=None, n_dirs=72):
    """Vertices of {x_dims | exists u: (x, u) in the mode's domain, x_rest = at}: the state-space
    shadow of the domain in the plotted plane (support function over ``n_dirs`` directions; its
    LP optima are vertices, so the polygon is exact up to vertices the directions miss). None if
    empty."""
    D, d = mode.domain.A, mode.domain.b
    n = mode.A.shape[0]
    dims = list(dims)
    rest = [k for k in range(n) if k not in dims]
    x_rest = np.zeros(len(rest)) if at is None else np.asarray(at, float)[rest]
    A2 = np.hstack([D[:, dims], D[:, n:]])
    b2 = d - D[:, rest] @ x_rest if rest else d
    from .polytope import solve_lp

    pts = []
    for th in np.linspace(0, 2 * np.pi, n_dirs, endpoint=False):
        cost = np.zeros(A2.shape[1])
        cost[:2] = -np.array([np.cos(th), np.sin(th)])
        status, z, _ = solve_lp(cost, A2, b2)
        if status == "infeasible":
            return None
        if status == "optimal":
            pts.append(z[:2])
    if len(pts) < 3:
        return None
    from scipy.spatial import ConvexHull, QhullError

    P = np.unique(np.round(np.array(pts), 12), axis=0)
    try:
        hull = ConvexHull(P)
    except (QhullError, ValueError):
        return None
    return P[hull.vertices]


def _coverage_count(regions, lo, hi, dims, at, n, res=200):
    """Grid over the plotted box and the number of regions containing each point."""
    gx, gy = np.linspace(lo[0], hi[0], res), np.linspace(lo[1], hi[1], res)
    XX, YY = np.meshgrid(gx, gy)
    P = np.tile(np.zeros(n) if at is None else np.asarray(at, float), (XX.size, 1))
    P[:, dims[0]], P[:, dims[1]] = XX.ravel(), YY.ravel()
    count = np.zeros(XX.size, dtype=int)
    for reg in regions:
        if reg is None:
            continue
        D, d = reg
        count += np.all(P @ np.asarray(D).T <= np.asarray(d) + 1e-12, axis=1)
    return gx, gy, count.reshape(XX.shape)


def _overlap_box(gx, gy, count):
    """Bounding box (x0, x1, y0, y1) of the densest overlap (points in at least the 90th
    percentile of the counts above one, and at least 2), padded; None if there is no overlap."""
    many = count[count >= 2]
    if many.size == 0:
        return None
    thr = max(2, int(np.percentile(many, 90)))
    iy, ix = np.nonzero(count >= thr)
    x0, x1, y0, y1 = gx[ix.min()], gx[ix.max()], gy[iy.min()], gy[iy.max()]
    px, py = 0.15 * (x1 - x0) + 0.02 * (gx[-1] - gx[0]), 0.15 * (y1 - y0) + 0.02 * (gy[-1] - gy[0])
    return (max(gx[0], x0 - px), min(gx[-1], x1 + px), max(gy[0], y0 - py), min(gy[-1], y1 + py))


def save_figure(fig, path, dpi: int):
    """fig as a PNG at ``path``, atomically: written to a temporary file beside it and renamed, so
    that a full disk or a failed draw leaves the previous file (or none), never a truncated one.
    Refuses a path that exists and is not a regular file (a device, a directory). Raises OSError
    naming the path and the reason; closes nothing (the caller owns fig)."""
    import os
    import secrets

    path = Path(path)
    if path.exists() and not path.is_file():
        raise OSError(f"cannot write the figure to {path}: it exists and is not a regular file")
    tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)   # the umask applies
    try:
        with os.fdopen(fd, "wb") as f:
            fig.savefig(f, dpi=dpi, format="png")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(e, OSError):
            raise OSError(e.errno, f"cannot write the figure to {path}: {e.strerror or e}") from e
        raise


# Directions of the support LPs that trace a vertex-form region's slice for n > 2.
_SLICE_DIRECTIONS = 72


def region_halfspaces(seq, dims=(0, 1), at=None):
    """(D, d) of a stored entry for the plots: its halfspaces, or for a vertex-form entry
    (region None, the region is conv(vertices)) the polygon of its slice through ``at`` in the
    plane ``dims`` as inequalities on those two coordinates (the other columns 0). n = 2: the hull
    of the vertices (exact). n > 2: the hull of the slice's support points in 72 directions (one
    LP each; the slice itself when it has at most 72 vertices, else inside it). None when the
    slice is empty or flat, or so thin that HiGHS cannot decide an LP on it (a slice at the edge
    of the region's range: nothing to draw)."""
    from scipy.spatial import ConvexHull, QhullError

    from .polytope import LpError, solve_lp

    if seq.region is not None:
        return seq.region.A, seq.region.b
    V = np.asarray(seq.vertices, float)
    k, n = V.shape
    dims = list(dims)
    rest = [i for i in range(n) if i not in dims]
    if rest:
        x_rest = np.zeros(len(rest)) if at is None else np.asarray(at, float)[rest]
        tol = 1e-9 * (1.0 + np.abs(V).max())
        if np.any(x_rest < V[:, rest].min(axis=0) - tol) or np.any(x_rest > V[:, rest].max(axis=0) + tol):
            return None
        # max c'y over y = V_dims' lam, lam >= 0, sum lam = 1, V_rest' lam = x_rest
        A_eq = np.vstack([np.ones((1, k)), V[:, rest].T])
        b_eq = np.concatenate([[1.0], x_rest])
        pts = []
        for t in np.linspace(0.0, 2 * np.pi, _SLICE_DIRECTIONS, endpoint=False):
            c = np.array([np.cos(t), np.sin(t)])
            try:
                status, lam, _ = solve_lp(-(V[:, dims] @ c), A_eq=A_eq, b_eq=b_eq,
                                          bounds=[(0, None)] * k)
            except LpError:
                return None
            if status != "optimal":
                return None
            pts.append(V[:, dims].T @ lam)
        P2 = np.array(pts)
    else:
        P2 = V[:, dims]
    try:
        hull = ConvexHull(P2)
    except (QhullError, ValueError):
        return None  # fewer than 3 points or all on a line: a flat slice
    D = np.zeros((len(hull.equations), n))
    D[:, dims] = hull.equations[:, :2]
    return D, -hull.equations[:, 2]


def map_regions(mmap, dims=(0, 1), at=None):
    """region_halfspaces of every stored entry, in map order (None where nothing is drawn)."""
    return [region_halfspaces(s, dims, at) for s in mmap.sequences]


def _polygon_area(V):
    """Area of a polygon (vertices in order), by the shoelace formula."""
    x, y = V[:, 0], V[:, 1]
    return 0.5 * abs(float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)))


def _draw_domains(ax, system, dims, at, names):
    """Dashed outline of each mode's domain in the plane (the contact surfaces are where they
    meet); returns legend handles."""
    handles = []
    for i, md in enumerate(system.modes):
        V = domain_polygon(md, dims, at)
        if V is None:
            continue
        (h,) = ax.plot(np.r_[V[:, 0], V[0, 0]], np.r_[V[:, 1], V[0, 1]], ls=(0, (4, 2)), lw=1.4,
                       color=f"C{i % 10}" if system.n_modes > 1 else "k",
                       label=f"domain of mode {i + 1} ({md.name or names[i]})")
        handles.append(h)
    return handles


def plot_coverage(mmap, path, dims=(0, 1), at=None, title=None, label_sequences=False) -> dict:
    """The inner approximations of the map (paper Fig. 5 top) with the mode domains, and a second
    panel that zooms on the densest overlap and counts the sequences covering each state.
    Axes carry the state names and units; the caption says the regions are clipped to the
    sample box. Returns what was drawn."""
    plt = _pyplot()
    from matplotlib.patches import Patch, Rectangle

    prob = mmap.problem
    system = prob.system
    if prob.n < 2:
        raise ValueError("plot coverage needs a state of dimension >= 2")
    dims = tuple(int(i) for i in dims)
    if len(dims) != 2 or dims[0] == dims[1] or not all(0 <= i < prob.n for i in dims):
        raise ValueError(f"--dims must be two different coordinates in 1..{prob.n}")
    xnames, _ = coordinate_names(system, mmap.metadata)
    mode_names = [md.name or f"mode {i + 1}" for i, md in enumerate(system.modes)]
    regions = map_regions(mmap, dims, at)
    strings = [mode_string(s.z) for s in mmap.sequences]
    cmap = plt.get_cmap("tab20")
    colors = [cmap(k % 20) for k in range(len(regions))]
    if prob.sample_box is not None:
        lo = np.asarray(prob.sample_box[0], float)[list(dims)]
        hi = np.asarray(prob.sample_box[1], float)[list(dims)]
    else:  # the regions' own extent
        Vs = [v for v in (polygon_2d(*r, dims, at) for r in regions if r is not None)
              if v is not None]
        allv = np.vstack(Vs) if Vs else np.array([[-1.0, -1.0], [1.0, 1.0]])
        lo, hi = allv.min(axis=0), allv.max(axis=0)

    fig, (ax, az) = plt.subplots(1, 2, figsize=(12.5, 5.6), gridspec_kw=dict(width_ratios=[1, 1]))
    drawn = plot_regions(ax, regions, dims, at, colors=colors,
                         labels=strings if label_sequences else None)
    dom_handles = _draw_domains(ax, system, dims, at, mode_names)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_xlabel(xnames[dims[0]])
    ax.set_ylabel(xnames[dims[1]])
    sl = "" if prob.n == 2 else " (slice)"
    ax.set_title(title or f"{prob.name}: {len(mmap.sequences)} mode sequences{sl}")

    # Second panel: the densest overlap, zoomed, with the number of sequences covering each state.
    gx, gy, count = _coverage_count(regions, lo, hi, dims, at, prob.n)
    box = _overlap_box(gx, gy, count)
    if box is not None and (box[1] - box[0]) * (box[3] - box[2]) > 0.5 * (hi[0] - lo[0]) * (hi[1] - lo[1]):
        box = None  # the overlap is spread out: a zoom would show the same as the whole box
    zoom = box if box is not None else (lo[0], hi[0], lo[1], hi[1])
    zgx, zgy, zcount = _coverage_count(regions, (zoom[0], zoom[2]), (zoom[1], zoom[3]), dims, at, prob.n)
    vmax = max(1, int(zcount.max()))
    im = az.imshow(np.ma.masked_equal(zcount, 0), origin="lower", aspect="auto",
                   extent=(zoom[0], zoom[1], zoom[2], zoom[3]),
                   cmap=plt.get_cmap("viridis", vmax), vmin=0.5, vmax=vmax + 0.5)
    plot_regions(az, regions, dims, at, colors=colors, alpha=0.0)
    _draw_domains(az, system, dims, at, mode_names)
    az.set_xlim(zoom[0], zoom[1])
    az.set_ylim(zoom[2], zoom[3])
    az.set_xlabel(xnames[dims[0]])
    az.set_ylabel(xnames[dims[1]])
    az.set_title("overlap, zoomed: sequences containing x" if box is not None
                 else "sequences containing x")
    cb = fig.colorbar(im, ax=az, ticks=range(1, vmax + 1) if vmax <= 12 else None)
    cb.set_label("number of stored sequences whose region contains x")
    if box is not None:
        ax.add_patch(Rectangle((zoom[0], zoom[2]), zoom[1] - zoom[0], zoom[3] - zoom[2], fill=False,
                               ec="k", lw=1.0, ls="-"))
        ax.annotate("zoom", (zoom[1], zoom[3]), fontsize=8, ha="right", va="bottom")

    # Legend: the mode strings of the sequences (largest first when there are many), the domains.
    shown = list(range(len(regions)))
    if len(shown) > 24:
        sizes = []
        for r in regions:
            V = None if r is None else polygon_2d(*r, dims, at)
            sizes.append(0.0 if V is None else _polygon_area(V))
        shown = list(np.argsort(sizes)[::-1][:24])
    handles = [Patch(fc=colors[k], alpha=0.5, ec=colors[k], label=strings[k]) for k in shown]
    if len(shown) < len(regions):
        handles.append(Patch(fc="none", ec="none", label=f"... and {len(regions) - len(shown)} more"))
    leg_title = ("mode sequences (mode x steps; " + ", ".join(f"{i + 1} = {nm}" for i, nm in
                                                          enumerate(mode_names)) + ")")
    fig.legend(handles=handles + dom_handles, loc="lower center", ncol=min(6, max(1, len(handles) // 3 + 1)),
               fontsize=7, title=leg_title, title_fontsize=8, frameon=False, bbox_to_anchor=(0.5, 0.06))
    rows = int(np.ceil((len(handles) + len(dom_handles)) / min(6, max(1, len(handles) // 3 + 1))))
    if prob.sample_box is not None:
        blo, bhi = prob.sample_box
        box_txt = " x ".join(f"[{blo[i]:g}, {bhi[i]:g}]" for i in dims)
        caption = (f"Regions (inner approximations of the stored sequences' feasible sets) clipped to the "
                   f"sample box {box_txt} of {xnames[dims[0]]}, {xnames[dims[1]]}")
    else:
        caption = "Regions: inner approximations of the stored sequences' feasible sets"
    if prob.n > 2:
        caption += "; slice through x = " + ("0" if at is None else np.array2string(np.asarray(at), precision=3))
    caption += ". Dashed: the domains of the modes (state-space shadows; contacts where they meet)."
    fig.text(0.5, 0.01, caption, ha="center", va="bottom", fontsize=8, wrap=True)
    fig.tight_layout(rect=(0, 0.08 + 0.028 * (rows + 1), 1, 1))
    save_figure(fig, path, dpi=130)
    plt.close(fig)
    return {"path": str(path), "sequences": len(mmap.sequences), "drawn": drawn,
            "dims": [i + 1 for i in dims], "overlap_box": None if box is None else [float(v) for v in box],
            "max_overlap": int(max(count.max(), zcount.max())), "mode_numbering": "1-based"}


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
    save_figure(fig, path, dpi=150)
    plt.close(fig)


# Closed-loop logs -------------------------------------------------------------------------
def _names_from_map(map_path):
    """(system, metadata) of a map file for names and units; (None, {}) if it cannot be read."""
    if not map_path:
        return None, {}
    try:
        from .map_file import read_map

        m = read_map(map_path)
        return m.problem.system, m.metadata
    except Exception:  # names are decoration only
        return None, {}


def plot_log(log, png, title: str = "", period_s: float = 0.01, mode_names=None, system=None,
             metadata=None) -> str:
    """PNG of state, input and mode (1-based, with names) against time: pushes as dashed lines
    and fallback steps as crosses, both in the legends, which sit right of the data. Names and
    units from ``system`` (the map's) when given. ``log``: anything with ``trajectory()`` giving a
    modemap.simulation.Trajectory (an lcm_loop.LoopLog, or a Trajectory)."""
    from matplotlib.lines import Line2D

    plt = _pyplot()
    steps, X, U, modes, pushed, sources, _ = log.trajectory()
    t = steps * period_s
    if system is not None and system.n == X.shape[1]:
        xnames, unames = coordinate_names(system, metadata)
        mode_names = mode_names or [md.name for md in system.modes]
    else:
        xnames = [f"x{i + 1}" for i in range(X.shape[1])]
        unames = [f"u{i + 1}" for i in range(U.shape[1])]
    fig, ax = plt.subplots(3, 1, figsize=(9.5, 7), sharex=True, constrained_layout=True)
    for i in range(X.shape[1]):
        ax[0].plot(t, X[:, i], label=xnames[i])
    ax[0].set_ylabel("state")
    for i in range(U.shape[1]):
        ax[1].step(t, U[:, i], where="post", label=unames[i] if i < len(unames) else f"u{i + 1}")
    fb = sources > 0
    if fb.any():
        ax[1].plot(t[fb], U[fb, 0], "rx", label="fallback step")
    ax[1].set_ylabel("input")
    ax[2].step(t, np.where(modes >= 0, modes + 1, np.nan), where="post", color="k")
    ax[2].set_ylabel("mode (1-based)")
    nm = max(int(np.nanmax(np.r_[modes, 0])) + 1, len(mode_names or []))
    ax[2].set_yticks(range(1, nm + 1))
    if mode_names:
        ax[2].set_yticklabels([f"{i + 1} {n}" for i, n in enumerate(mode_names)] +
                              [str(i + 1) for i in range(len(mode_names), nm)])
    ax[2].set_xlabel("time [s]")
    for a in ax:
        for tp in t[pushed]:
            a.axvline(tp, color="tab:red", ls="--", lw=1)
        a.grid(alpha=0.3)
    push_handle = [Line2D([], [], color="tab:red", ls="--", lw=1, label="push")] if pushed.any() else []
    for a in ax[:2]:
        h, _ = a.get_legend_handles_labels()
        a.legend(handles=h + push_handle, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
                 borderaxespad=0)
    if push_handle:
        ax[2].legend(handles=push_handle, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
                     borderaxespad=0)
    if title:
        ax[0].set_title(title)
    save_figure(fig, png, dpi=110)
    plt.close(fig)
    return str(png)


def animate_log(log, path, period_s: float = 0.01, mmap=None, dims=(0, 1), fps: int = 25,
                max_frames: int = 200, title: str = "", system=None, draw=None,
                progress=None) -> dict:
    """An animated GIF of a recorded closed loop (matplotlib's Pillow writer): the state moving
    through the plane ``dims`` over the map's regions and mode domains, coloured by its mode, and
    beside it the system drawn by ``draw(ax, x, u)`` when given (systems.load_system of a system
    the user names: the pendulum's module defines one; never taken from the map), else the state
    against time. Names and units from ``system`` (a PwaSystem) when given, else the map's
    metadata. At most ``max_frames`` frames (every k-th step). ``progress(done, total)`` is
    called after each frame written. ``log`` as for ``plot_log``."""
    plt = _pyplot()
    from matplotlib.animation import FuncAnimation, PillowWriter

    steps, X, U, modes, pushed, sources, _ = log.trajectory()
    if len(X) < 2:
        raise ValueError("the log holds fewer than two states: nothing to animate")
    n = X.shape[1]
    dims = tuple(int(i) for i in dims)
    if len(dims) != 2 or dims[0] == dims[1] or not all(0 <= i < n for i in dims):
        raise ValueError(f"dims must be two different coordinates in 1..{n}")
    named = system if system is not None and system.n == n else None
    system = mmap.problem.system if mmap is not None and mmap.problem.n == n else None
    meta = mmap.metadata if mmap is not None else {}
    xnames, unames = (coordinate_names(named or system, meta) if (named or system) is not None else
                      ([f"x{i + 1}" for i in range(n)], [f"u{i + 1}" for i in range(U.shape[1])]))
    mode_names = [md.name for md in (system or named).modes] if (system or named) is not None else []
    t = steps * period_s
    stride = max(1, int(np.ceil(len(X) / max_frames)))
    frames = list(range(0, len(X), stride))
    if frames[-1] != len(X) - 1:
        frames.append(len(X) - 1)

    fig, (ap, ar) = plt.subplots(1, 2, figsize=(10, 4.6), gridspec_kw=dict(width_ratios=[1.3, 1]))
    if mmap is not None and system is not None:
        at = np.zeros(n)
        plot_regions(ap, map_regions(mmap, dims, at), dims, at, alpha=0.12,
                     edge=False, colors=["0.55"] * len(mmap.sequences))
        _draw_domains(ap, system, dims, at, mode_names)
    ap.plot(X[:, dims[0]], X[:, dims[1]], color="0.75", lw=0.8)
    (trail,) = ap.plot([], [], color="k", lw=1.4)
    (dot,) = ap.plot([], [], "o", ms=8)
    pad = 0.1 * (X[:, list(dims)].max(axis=0) - X[:, list(dims)].min(axis=0) + 1e-9)
    lo = X[:, list(dims)].min(axis=0) - pad
    hi = X[:, list(dims)].max(axis=0) + pad
    if mmap is not None and mmap.problem.sample_box is not None:
        blo, bhi = (np.asarray(v, float)[list(dims)] for v in mmap.problem.sample_box)
        lo, hi = np.minimum(lo, blo), np.maximum(hi, bhi)
    ap.set_xlim(lo[0], hi[0])
    ap.set_ylim(lo[1], hi[1])
    ap.set_xlabel(xnames[dims[0]])
    ap.set_ylabel(xnames[dims[1]])
    if mmap is not None:
        ap.legend(loc="lower left", fontsize=7)
    text = ap.text(0.02, 0.97, "", transform=ap.transAxes, va="top", fontsize=8, family="monospace")
    if draw is None:
        for i in range(n):
            ar.plot(t, X[:, i], lw=1, label=xnames[i])
        cursor = ar.axvline(t[0], color="k", lw=1)
        ar.set_xlabel("time [s]")
        ar.legend(loc="upper right", fontsize=7)
    for tp in t[pushed]:
        if draw is None:
            ar.axvline(tp, color="tab:red", ls="--", lw=1)
    fig.suptitle(title or "closed loop")
    fig.tight_layout()
    drawn = []

    def update(k):
        i = frames[k]
        lo_i = max(0, i - 40)
        trail.set_data(X[lo_i:i + 1, dims[0]], X[lo_i:i + 1, dims[1]])
        dot.set_data([X[i, dims[0]]], [X[i, dims[1]]])
        md = int(modes[i]) if i < len(modes) else -1
        dot.set_color(f"C{md % 10}" if md >= 0 else "0.4")
        name = (f" {mode_names[md]}" if 0 <= md < len(mode_names) else "")
        recent_push = bool(pushed[max(0, i - stride + 1):i + 1].any())
        u = U[i]
        text.set_text(f"t = {t[i]:5.2f} s   mode {md + 1 if md >= 0 else '-'}{name}\n"
                      + ", ".join(f"{unames[j].split(' ')[0]} = {u[j]:+.2f}" for j in range(min(len(u), 3))
                                  if np.isfinite(u[j]))
                      + ("   PUSH" if recent_push else ""))
        if draw is not None:
            for a in drawn:
                a.remove()
            drawn.clear()
            drawn.extend(draw(ar, X[i], U[i]))
            ar.set_title(f"t = {t[i]:.2f} s" + ("  (push)" if recent_push else ""), fontsize=9)
        else:
            cursor.set_xdata([t[i], t[i]])
        return [trail, dot, text]

    anim = FuncAnimation(fig, update, frames=len(frames), blit=False)
    anim.save(str(path), writer=PillowWriter(fps=fps),
              progress_callback=None if progress is None else (lambda i, total: progress(i + 1, total)))
    plt.close(fig)
    return {"path": str(path), "frames": len(frames), "stride": stride, "fps": fps,
            "duration_s": round(len(frames) / fps, 2), "system_drawn": draw is not None,
            "state_names": list(xnames)}


def plot_frames(path, runs, draw, taus=(0, 1, 2, 4, 8, 16, 100), period_s: float = 0.1,
                title: str = "") -> dict:
    """Snapshots of closed loops in the style of the paper's Fig. 7: one row per run, one panel per
    time step tau in ``taus`` (clipped to the run's length), each drawn by the system's
    ``draw(ax, x, u)``. ``runs``: list of (label, states (T+1, n), inputs (T, m))."""
    plt = _pyplot()
    taus = list(taus)
    fig, axes = plt.subplots(len(runs), len(taus), figsize=(2.1 * len(taus), 1.9 * len(runs)),
                             squeeze=False)
    for row, (label, X, U) in enumerate(runs):
        for col, tau in enumerate(taus):
            ax = axes[row][col]
            k = min(int(tau), len(X) - 1)
            u = U[k] if k < len(U) else None
            draw(ax, X[k], u)
            ax.set_title(f"tau = {k}" + (f" ({k * period_s:.1f} s)" if period_s else ""), fontsize=8)
            if col == 0:
                ax.set_ylabel(label, fontsize=9)
    fig.suptitle(title or "closed loop", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return {"path": str(path), "runs": len(runs), "taus": taus}
