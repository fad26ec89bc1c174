"""Figure of the reachable workspace: the slice boundaries in the (psi, theta) plane, by z."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_workspace"]


def plot_workspace(ws, *, cmap="viridis", show_poses=False):
    """Slice boundaries of a :class:`~pkmerror.workspace.Workspace` as closed polar curves.

    Left: every slice boundary in the (psi, theta) plane, degrees, coloured by the slice centre z
    (mm), with the bisection cap dashed.  Right: the same curves stacked at their z in 3D.
    ``show_poses`` adds the sample grid poses of the middle slice to the left panel.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    closed = np.append(ws.ray_angles, ws.ray_angles[:1])
    rho = np.degrees(np.concatenate([ws.boundary, ws.boundary[:, :1]], axis=1))     # (n_slices, rays + 1)
    psi, theta = rho * np.cos(closed), rho * np.sin(closed)
    z = ws.z_slices
    norm = Normalize(vmin=float(z.min()), vmax=float(z.max()) if z.max() > z.min() else float(z.min()) + 1.0)
    mappable = ScalarMappable(norm=norm, cmap=cmap)

    fig = Figure(figsize=(11.0, 4.8), layout="constrained")
    flat = fig.add_subplot(1, 2, 1)
    stack = fig.add_subplot(1, 2, 2, projection="3d")
    for k in range(z.size):
        color = mappable.to_rgba(z[k])
        flat.plot(psi[k], theta[k], color=color, lw=1.2)
        stack.plot(psi[k], theta[k], np.full(closed.size, z[k]), color=color, lw=1.0)
    cap = float(ws.settings.get("cap_deg", np.degrees(ws.boundary.max())))
    circle = np.linspace(0.0, 2.0 * np.pi, 181)
    flat.plot(cap * np.cos(circle), cap * np.sin(circle), "k--", lw=0.7, label=f"bisection cap {cap:g}°")
    if show_poses and ws.n_poses:
        mid = ws.poses[ws.pose_slice == ws.mid_slice]
        flat.plot(np.degrees(mid[:, 1]), np.degrees(mid[:, 2]), ".", ms=1.5, color="0.4",
                  label=f"grid poses, z = {z[ws.mid_slice]:.1f} mm")
    flat.set_aspect("equal")
    flat.set_xlabel("ψ (deg)")
    flat.set_ylabel("θ (deg)")
    flat.set_title(f"slice boundaries, V = {ws.volume:.1f} mm·rad², {ws.n_poses} grid poses")
    flat.legend(loc="lower right", fontsize="small")
    fig.colorbar(mappable, ax=flat, label="slice centre z (mm)")
    stack.set_xlabel("ψ (deg)")
    stack.set_ylabel("θ (deg)")
    stack.set_zlabel("z (mm)")
    stack.set_title(f"{ws.head or 'head'}: {z.size} slices × {ws.ray_angles.size} rays")
    return fig
