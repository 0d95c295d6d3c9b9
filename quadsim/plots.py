"""Matplotlib figures of a run: the states and thrusts against time (the seeds' figures).

``plot_trajectory(traj, "run.png")`` draws every state against its reference,
the commanded and applied thrusts with the thrust limits, the path in the
plane of flight, and the disturbance kicks as vertical lines.  Headless (Agg).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_trajectory", "plot_states", "STATE_LABELS"]

STATE_LABELS = {
    "planar": ("x [m]", "vx [m/s]", "y [m]", "vy [m/s]", "theta [rad]", "omega [rad/s]"),
    "chardonnay": ("vn [m/s]", "vd [m/s]", "theta [rad]", "theta_dot [rad/s]", "gamma [rad]",
                   "gamma_dot [rad/s]", "rn [m]", "rd [m]"),
}
_PLANE = {"planar": (0, 2, "x [m]", "y [m]", 1.0), "chardonnay": (6, 7, "rn [m]", "-rd (up) [m]", -1.0)}


def _figure(nrows, ncols, **kw):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt.subplots(nrows, ncols, **kw)


def plot_states(ax_list, traj, *, label="closed loop", reference=True):
    t = traj.times
    labels = STATE_LABELS[traj.kind]
    for j, ax in enumerate(ax_list):
        ax.plot(t, traj.states[:, j], label=label, lw=1.4)
        if reference and traj.reference is not None:
            n = min(len(t), len(traj.reference))
            ax.plot(t[:n], traj.reference[:n, j], "k--", lw=0.9, label="reference")
        for ts in traj.kick_times:
            ax.axvline(ts, color="tab:red", alpha=0.25, lw=0.8)
        ax.set_ylabel(labels[j])
        ax.grid(alpha=0.3)


def plot_trajectory(traj, path=None, *, title: str | None = None):
    """Draw ``traj``; save to ``path`` (PNG) when given.  Returns the figure."""
    nx = traj.states.shape[1]
    ncols = 2
    nrows = (nx + 1) // 2 + 1
    fig, axes = _figure(nrows, ncols, figsize=(11, 2.3 * nrows), constrained_layout=True)
    axes = axes.ravel()
    plot_states(axes[:nx], traj)
    t = traj.times[:-1]
    ax = axes[nx]
    for j in range(traj.controls.shape[1]):
        ax.step(t, traj.controls[:, j], where="post", lw=1.2, label=f"u{j + 1} commanded")
        ax.step(t, traj.applied[:, j], where="post", lw=0.8, ls=":", label=f"u{j + 1} applied")
    lo, hi = traj.params.get("u_min"), traj.params.get("u_max")
    for b in (lo, hi):
        if b is not None:
            ax.axhline(b, color="k", lw=0.6, alpha=0.5)
    ax.set_ylabel("thrust [N]")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    ax = axes[nx + 1] if nx + 1 < len(axes) else None
    if ax is not None:
        ix, iy, lx, ly, sign = _PLANE[traj.kind]
        ax.plot(traj.states[:, ix], sign * traj.states[:, iy], lw=1.4, label="travelled")
        if traj.reference is not None:
            ax.plot(traj.reference[:, ix], sign * traj.reference[:, iy], "k--", lw=0.9, label="reference")
        for _, w in traj.waypoints or []:
            ax.plot(w[ix], sign * w[iy], "o", color="tab:orange", ms=7)
        ax.set_xlabel(lx)
        ax.set_ylabel(ly)
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    for a in axes[nx + 2:]:
        a.set_visible(False)
    for a in axes[max(0, nx - 2):nx]:
        a.set_xlabel("t [s]")
    axes[nx].set_xlabel("t [s]")
    status = "" if traj.ok else f"  FAILED at step {traj.failed_step}"
    fig.suptitle(title or f"{traj.scenario} on {traj.plant}"
                 f"{' with disturbance (seed %d)' % traj.seed if traj.disturbance else ''}"
                 f"{'  mismatch: ' + traj.meta.get('mismatch_str', '') if traj.meta.get('mismatch_str', 'none') != 'none' else ''}"
                 f"{status}")
    if path is not None:
        fig.savefig(Path(path), dpi=110)
        import matplotlib.pyplot as plt

        plt.close(fig)
    return fig
