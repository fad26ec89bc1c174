"""3D drawings of a head at a pose (the paper's Figures 1-2), an animation along a path, and the
accuracy-along-a-path figure.

The geometry of a drawing is computed apart from the plotting (:func:`head_geometry` returns
points, segments, joints, frames and the error ellipsoid as arrays in mm), so tests compare it
with the kinematics rather than pictures, and a report can draw it with another library.

Conventions: points in the base frame {O}, mm; the pose (z, psi, theta) in mm and rad; limbs and
slots are numbered as in the labels (``dx_1_0``: limb 1, slot 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors_base import InputError

__all__ = [
    "JOINT_MARKERS",
    "JointGlyph",
    "FrameGlyph",
    "ErrorEllipsoid",
    "HeadGeometry",
    "head_geometry",
    "draw_head",
    "animate_head",
    "plot_path_accuracy",
]

#: matplotlib marker of each joint type: P square, R circle, U diamond, S star
JOINT_MARKERS = {"P": "s", "R": "o", "U": "D", "S": "*"}
_JOINT_NAMES = {"P": "P (actuated prismatic)", "R": "R (revolute)", "U": "U (universal)", "S": "S (spherical)"}
_AXIS_COLOURS = ("tab:red", "tab:green", "tab:blue")
_LIMB_COLOURS = ("tab:orange", "tab:purple", "tab:brown", "tab:olive", "tab:cyan", "tab:pink")


@dataclass(frozen=True)
class JointGlyph:
    """One physical joint: ``kind`` P, R, U or S at ``position`` (3,) mm with unit ``axes`` (k, 3)
    (P: the rail; R: its axis; U: U1 then U2; S: S1, S2, S3)."""

    limb: int
    kind: str
    position: np.ndarray
    axes: np.ndarray

    @property
    def label(self) -> str:
        return f"{self.kind}{self.limb}"


@dataclass(frozen=True)
class FrameGlyph:
    """A coordinate frame: ``origin`` (3,) mm, ``axes`` (3, 3) with the unit x, y, z axes as
    *columns* (a rotation matrix), drawn ``length`` mm long and named ``axis_names``."""

    label: str
    origin: np.ndarray
    axes: np.ndarray
    length: float
    axis_names: tuple = ("x", "y", "z")


@dataclass(frozen=True)
class ErrorEllipsoid:
    """The position-error ellipsoid of a point (o' here), from the analytic covariance.

    covariance : (3, 3) mm^2 of (dx, dy, dz) in world axes
    probability : float, the probability content (0.9973: chi-square 3 dof quantile)
    semi_axes : (3,) mm, true size (ascending);  directions : (3, 3), unit axes as columns
    scale : float, drawing magnification;  surface : (nu, nv, 3) mm, the *scaled* surface around centre
    """

    center: np.ndarray
    covariance: np.ndarray
    probability: float
    semi_axes: np.ndarray
    directions: np.ndarray
    scale: float
    surface: np.ndarray
    model: int

    @property
    def label(self) -> str:
        return (f"{100 * self.probability:.2f} % error ellipsoid of o' (model {self.model}), "
                f"drawn x{self.scale:g}; largest semi-axis {self.semi_axes[-1] * 1000:.3g} µm")


@dataclass(frozen=True)
class HeadGeometry:
    """Everything a drawing of the head at one pose shows, in {O}, mm.

    pose : (3,) z (mm), psi, theta (rad);  feasible : bool;  reason : str
    points : dict name -> (3,)   "O", "o'", "A1".."A3", "M1".., "B1".., and "tip" with a tool
    segments : dict kind -> (n, 2, 3)   "base", "rail", "slider", "link", "platform", "tool"
    joints : tuple of JointGlyph;  frames : tuple of FrameGlyph ("O-xyz", "o'-uvw", then slot frames)
    ellipsoid : ErrorEllipsoid or None;  notes : tuple of str (e.g. why no ellipsoid)
    """

    head_name: str
    pose: np.ndarray
    feasible: bool
    reason: str
    points: dict
    segments: dict
    joints: tuple
    frames: tuple
    ellipsoid: ErrorEllipsoid | None = None
    notes: tuple = field(default_factory=tuple)

    def all_points(self) -> np.ndarray:
        """(n, 3) every point of the drawing (for axis limits)."""
        pts = [np.stack(list(self.points.values()))]
        pts += [s.reshape(-1, 3) for s in self.segments.values() if s.size]
        pts += [f.origin + f.length * f.axes.T for f in self.frames]
        if self.ellipsoid is not None:
            pts.append(self.ellipsoid.surface.reshape(-1, 3))
        return np.concatenate(pts)


def _nice_scale(value: float) -> float:
    """Largest 1-2-5 x 10^k not above ``value`` (a readable magnification)."""
    if not np.isfinite(value) or value <= 0:
        return 1.0
    exponent = np.floor(np.log10(value))
    for mantissa in (5.0, 2.0, 1.0):
        if mantissa * 10**exponent <= value:
            return float(mantissa * 10**exponent)
    return float(10**exponent)


def _ellipsoid(head, kin, *, model, error_set, couple_scale, scale, probability_chi2, resolution=24):
    from ..model import ErrorModel
    from ..toolpath import P9973_CHI2, condition_number, error_covariance

    em = ErrorModel(head, model=model, error_set=error_set, couple_scale=couple_scale)
    jac = em.jacobian(kin)
    if (kin.status & 1) or not condition_number(jac) < 1e8:
        return None, em.model
    coefficients = em.evaluate(kin)
    covariance = error_covariance(head, coefficients, error_set=error_set)[0][:3, :3]
    variances, directions = np.linalg.eigh(covariance)
    chi2 = P9973_CHI2 if probability_chi2 is None else probability_chi2
    semi_axes = np.sqrt(chi2 * np.maximum(variances, 0.0))
    if scale is None:
        # Largest semi-axis drawn at about 0.4 rb: visible next to the platform, never hiding it.
        scale = _nice_scale(0.4 * head.rb / max(semi_axes[-1], 1e-300))
    u = np.linspace(0.0, 2 * np.pi, resolution)
    v = np.linspace(0.0, np.pi, resolution // 2)
    sphere = np.stack([np.outer(np.cos(u), np.sin(v)), np.outer(np.sin(u), np.sin(v)),
                       np.outer(np.ones_like(u), np.cos(v))], axis=-1)            # (nu, nv, 3)
    surface = kin.position + scale * (sphere * semi_axes) @ directions.T
    from scipy.stats import chi2 as chi2_distribution

    probability = float(chi2_distribution.cdf(chi2, 3))
    return ErrorEllipsoid(kin.position.copy(), covariance, probability, semi_axes, directions, float(scale),
                          surface, em.model), em.model


def head_geometry(head, z, psi, theta, *, frames_limb: int | None = None, ellipsoid: bool = False,
                  ellipsoid_scale: float | None = None, tool_length: float = 0.0, model: int | None = None,
                  error_set: str = "paper68", couple_scale: float = 1.0, frame_length: float | None = None,
                  ellipsoid_chi2: float | None = None) -> HeadGeometry:
    """The geometry of a drawing of ``head`` at one pose.

    Parameters
    ----------
    head : Mechanism
    z : float, mm;  psi, theta : float, rad
    frames_limb : int, optional      1-based limb whose slot frames {limb, slot} are added (Fig. 2)
    ellipsoid : bool                 add the 99.73 % position-error ellipsoid of o' (analytic
                                     covariance E Sigma E^T + E_q Sigma_q E_q^T, sigma = tolerance / 6,
                                     the preset's default model unless ``model``)
    ellipsoid_scale : float, optional   magnification; default: a 1-2-5 value giving ~0.4 rb
    tool_length : float, mm          draw a tool of this length along w
    frame_length : float, mm         length of the O-xyz and o'-uvw axes (default 0.4 rb)
    ellipsoid_chi2 : float, optional    chi-square value of the ellipsoid (default 3 dof at 0.9973)

    Returns
    -------
    HeadGeometry
    """
    from ..kinematics import inverse_kinematics, limb_chains

    if frames_limb is not None and not (isinstance(frames_limb, (int, np.integer)) and 1 <= frames_limb <= head.n_limbs):
        raise InputError(f"--frames: limb must be an integer 1..{head.n_limbs}, got {frames_limb!r}")
    if ellipsoid_scale is not None and not (np.isfinite(ellipsoid_scale) and ellipsoid_scale > 0):
        raise InputError(f"--scale: must be a positive number, got {ellipsoid_scale!r}")
    if not (np.isfinite(tool_length) and tool_length >= 0):
        raise InputError(f"--tool-length: must be a finite length >= 0 mm, got {tool_length!r}")
    for name, value in (("z", z), ("psi", psi), ("theta", theta)):
        if np.ndim(value) != 0:
            raise InputError(f"pose.{name}: draw one pose at a time (got shape {np.shape(value)})")
    kin = inverse_kinematics(head, float(z), float(psi), float(theta))
    notes = []
    if kin.status & 1:
        notes.append("no real IK solution: links drawn at the closest reach, not to scale")
    length = 0.4 * head.rb if frame_length is None else float(frame_length)
    A, M, B = kin.A, kin.M, kin.B
    p, R = kin.position, kin.rotation
    lo, hi = head.stroke
    rails = np.stack([np.stack([A[k] + lo * limb.rail, A[k] + hi * limb.rail]) for k, limb in enumerate(head.limbs)])
    half_slider = 0.06 * head.a
    sliders = np.stack([np.stack([M[k] - half_slider * limb.rail, M[k] + half_slider * limb.rail])
                        for k, limb in enumerate(head.limbs)])
    closed = lambda pts: np.stack([pts, np.roll(pts, -1, axis=0)], axis=1)   # noqa: E731 - polygon edges
    segments = {
        "base": closed(A),
        "rail": rails,
        "slider": sliders,
        "link": np.stack([M, B], axis=1),
        "platform": closed(B),
    }
    points = {"O": np.zeros(3), "o'": p.copy()}
    for k in range(head.n_limbs):
        points[f"A{k + 1}"] = A[k].copy()
        points[f"M{k + 1}"] = M[k].copy()
        points[f"B{k + 1}"] = B[k].copy()
    if tool_length > 0:
        tip = p + tool_length * R[:, 2]
        points["tip"] = tip
        segments["tool"] = np.stack([p, tip])[None]
    joints = []
    for k, limb in enumerate(head.limbs):
        slots = kin.frames[k]
        a_p = R @ limb.platform_axis
        joints.append(JointGlyph(k + 1, "P", M[k].copy(), limb.rail[None].copy()))
        joints.append(JointGlyph(k + 1, "R", M[k].copy(), limb.revolute_axis[None].copy()))
        if limb.distal == "U":
            joints.append(JointGlyph(k + 1, "U", B[k].copy(), np.stack([limb.revolute_axis, a_p])))
        else:
            # S modelled as S1 (the R axis), S2 (common normal), S3 (platform axis): model.md §3.
            joints.append(JointGlyph(k + 1, "S", B[k].copy(), np.stack([limb.revolute_axis, slots[3, :3, 1], a_p])))
    frames = [FrameGlyph("O-xyz", np.zeros(3), np.eye(3), length),
              FrameGlyph("o'-uvw", p.copy(), R.copy(), length, ("u", "v", "w"))]
    if frames_limb is not None:
        chain = limb_chains(head)[frames_limb - 1]
        slots = kin.frames[frames_limb - 1]
        for j, name in enumerate(chain.slot_names):
            frames.append(FrameGlyph(f"{{{frames_limb},{j}}} {name}", slots[j, :3, 3].copy(),
                                     slots[j, :3, :3].copy(), 0.6 * length))
    ell = None
    if ellipsoid:
        ell, used = _ellipsoid(head, kin, model=model, error_set=error_set, couple_scale=couple_scale,
                               scale=ellipsoid_scale, probability_chi2=ellipsoid_chi2)
        if ell is None:
            notes.append(f"no error ellipsoid: the pose is unreachable or singular for model {used}")
    return HeadGeometry(head.name, np.array([float(z), float(psi), float(theta)]), bool(kin.feasible),
                        str(kin.reason), points, segments, tuple(joints), tuple(frames), ell, tuple(notes))


def _limits(ax, pts, margin=0.08):
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo).max() * (1 + margin)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))


def _plot_geometry(ax, g: HeadGeometry, *, show_legend=True, limits=None):
    """Draw a HeadGeometry on a 3D axes."""
    from matplotlib.lines import Line2D
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    ax.add_collection3d(Poly3DCollection([g.segments["base"][:, 0]], facecolor="0.85", edgecolor="0.4", alpha=0.5))
    ax.add_collection3d(Poly3DCollection([g.segments["platform"][:, 0]], facecolor="lightsteelblue",
                                         edgecolor="steelblue", alpha=0.6))
    for seg in g.segments["rail"]:
        ax.plot(*seg.T, color="0.55", lw=4, solid_capstyle="butt")
    for seg in g.segments["slider"]:
        ax.plot(*seg.T, color="0.15", lw=7, solid_capstyle="butt")
    for k, seg in enumerate(g.segments["link"]):
        ax.plot(*seg.T, color=_LIMB_COLOURS[k % len(_LIMB_COLOURS)], lw=3)
        ax.text(*(0.5 * (seg[0] + seg[1])), f" limb {k + 1}", fontsize=7, color=_LIMB_COLOURS[k % len(_LIMB_COLOURS)])
    if "tool" in g.segments:
        ax.plot(*g.segments["tool"][0].T, color="k", lw=2.5)
        ax.text(*g.points["tip"], " tool tip", fontsize=7)
    bar = 0.12 * np.linalg.norm(g.points["B1"] - g.points["o'"])
    for j in g.joints:
        size = {"P": 9, "R": 6, "U": 7, "S": 11}[j.kind]
        ax.plot(*j.position[:, None], marker=JOINT_MARKERS[j.kind], ms=size, color="k" if j.kind == "P" else "w",
                mec="k", ls="none", zorder=5)
        if j.kind != "P":
            for axis in j.axes:
                ax.plot(*np.stack([j.position - bar * axis, j.position + bar * axis]).T, color="k", lw=1)
    for name in ("O", "o'"):
        ax.text(*g.points[name], f" {name}", fontsize=9, weight="bold")
    for name, pt in g.points.items():
        if name[0] in "AMB" and name[1:].isdigit():
            ax.text(*pt, f" {name}", fontsize=7, color="0.25")
    for f in g.frames:
        main = f.label in ("O-xyz", "o'-uvw")
        for c in range(3):
            end = f.origin + f.length * f.axes[:, c]
            ax.plot(*np.stack([f.origin, end]).T, color=_AXIS_COLOURS[c], lw=2 if main else 1.2)
            if main:
                ax.text(*end, f.axis_names[c], color=_AXIS_COLOURS[c], fontsize=8)
        if not main:
            # Frames sharing an origin (slider/link at M, the S bodies at B) get their labels stacked.
            slot = int(f.label.split(",")[1].split("}")[0])
            ax.text(*(f.origin + np.array([0.0, 0.0, -0.35 * f.length * (slot % 3)])), " " + f.label,
                    fontsize=6.5, color="darkslategray")
    if g.ellipsoid is not None:
        s = g.ellipsoid.surface
        ax.plot_surface(s[..., 0], s[..., 1], s[..., 2], color="crimson", alpha=0.35, linewidth=0)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    _limits(ax, g.all_points() if limits is None else limits)
    if show_legend:
        handles = [Line2D([], [], marker=JOINT_MARKERS[k], color="k" if k == "P" else "w", mec="k", ls="none",
                          label=_JOINT_NAMES[k]) for k in sorted({j.kind for j in g.joints}, key="PRUS".index)]
        if g.ellipsoid is not None:
            handles.append(Line2D([], [], color="crimson", lw=6, alpha=0.4, label=g.ellipsoid.label))
        ax.legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.8)


def _title(g: HeadGeometry) -> str:
    z, psi, theta = g.pose
    text = f"{g.head_name} at z = {z:.1f} mm, ψ = {np.degrees(psi):.1f}°, θ = {np.degrees(theta):.1f}°"
    if not g.feasible:
        text += f"\nNOT FEASIBLE: {g.reason}"
    return text


def draw_head(head, z, psi, theta, *, frames_limb: int | None = None, ellipsoid: bool = False,
              ellipsoid_scale: float | None = None, tool_length: float = 0.0, model: int | None = None,
              elev: float = 18.0, azim: float = -58.0, figsize=(7.5, 7.5), geometry: HeadGeometry | None = None):
    """3D drawing of ``head`` at pose (z mm, psi rad, theta rad): base, rails, sliders, links,
    joints by type (markers :data:`JOINT_MARKERS`), platform, O-xyz and o'-uvw, optionally the slot
    frames of limb ``frames_limb`` (1-based, the paper's Fig. 2) and the scaled error ellipsoid of o'.

    Returns a matplotlib Figure (never shown).  See :func:`head_geometry` for the parameters.
    """
    import matplotlib.pyplot as plt

    g = geometry or head_geometry(head, z, psi, theta, frames_limb=frames_limb, ellipsoid=ellipsoid,
                                  ellipsoid_scale=ellipsoid_scale, tool_length=tool_length, model=model)
    fig = plt.figure(figsize=figsize)
    ax = fig.add_subplot(projection="3d")
    _plot_geometry(ax, g)
    ax.view_init(elev=elev, azim=azim)
    title = _title(g)
    if g.notes:
        title += "\n" + "; ".join(g.notes)
    ax.set_title(title, fontsize=9, color="k" if g.feasible else "firebrick")
    fig.tight_layout()
    return fig


def animate_head(head, poses, out, *, fps: float = 8.0, max_frames: int = 60, tool_length: float = 0.0,
                 dpi: int = 70, figsize=(5.5, 5.5), elev: float = 18.0, azim: float = -58.0):
    """Write a GIF of ``head`` moving along ``poses`` (N, 3) of (z mm, psi rad, theta rad).

    At most ``max_frames`` evenly spaced poses are drawn (a small file); infeasible poses are drawn
    with their reason in red.  Uses matplotlib's PillowWriter (Pillow comes with matplotlib).

    Returns the path written.
    """
    from pathlib import Path

    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 3 or len(poses) == 0:
        raise InputError(f"animation: poses must have shape (N, 3), got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise InputError("animation: poses must be finite")
    out = Path(out)
    if out.suffix.lower() != ".gif":
        raise InputError(f"--out {out}: an animation is written as .gif")
    pick = np.unique(np.linspace(0, len(poses) - 1, min(max_frames, len(poses))).round().astype(int))
    geometries = [head_geometry(head, *poses[i], tool_length=tool_length) for i in pick]
    limits = np.concatenate([g.all_points() for g in geometries])
    fig = plt.figure(figsize=figsize)
    ax = fig.add_subplot(projection="3d")

    def frame(n):
        ax.clear()
        g = geometries[n]
        _plot_geometry(ax, g, show_legend=n == 0, limits=limits)
        ax.view_init(elev=elev, azim=azim)
        ax.set_title(f"point {pick[n]}: " + _title(g), fontsize=8, color="k" if g.feasible else "firebrick")

    animation = FuncAnimation(fig, frame, frames=len(geometries), interval=1000.0 / fps)
    animation.save(out, writer=PillowWriter(fps=fps), dpi=dpi)
    plt.close(fig)
    return out


def plot_path_accuracy(ds, *, figsize=(9.0, 8.0)):
    """Accuracy along a tool path (a :func:`pkmerror.toolpath.path_accuracy` Dataset).

    Three panels against the point index: terminal linear error (RMS, 99.73 %, each limb's coupled
    RMS contribution; the spec), the same for the angular error, and the condition number of J.
    Points that are not feasible are shaded grey, masked points (unreachable / singular) hatched,
    points over the spec marked red.  Returns a Figure.
    """
    import matplotlib.pyplot as plt

    point = ds.point.values
    fig, axes = plt.subplots(3, 1, figsize=figsize, sharex=True)
    infeasible = ~ds.feasible.values
    masked = ~ds.valid.values

    def shade(ax):
        for mask, style in ((infeasible, dict(color="0.85", lw=0)), (masked, dict(facecolor="none", hatch="///",
                                                                                   edgecolor="0.5", lw=0))):
            if mask.any():
                edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
                for a, b in zip(edges[::2], edges[1::2]):
                    ax.axvspan(point[a] - 0.5, point[b - 1] + 0.5, **style)

    panels = (("linear", 1000.0, "µm", "spec_linear_mm", "exceeds_linear"),
              ("angular", 180 / np.pi * 3600, "arcsec", "spec_angular_rad", "exceeds_angular"))
    for ax, (kind, factor, unit, spec_key, exceeds) in zip(axes, panels):
        shade(ax)
        ax.plot(point, ds[f"rms_{kind}"].values * factor, color="k", lw=1.6, label="RMS")
        ax.plot(point, ds[f"p9973_{kind}"].values * factor, color="k", lw=1.0, ls="--", label="99.73 %")
        for k in ds.limb.values:
            ax.plot(point, ds[f"limb_{kind}"].sel(limb=k).values * factor, lw=1.0,
                    color=_LIMB_COLOURS[(k - 1) % len(_LIMB_COLOURS)], label=f"limb {k} (coupled RMS)")
        spec = ds.attrs.get(spec_key)
        if isinstance(spec, (int, float, np.floating)):
            ax.axhline(spec * factor, color="firebrick", lw=1.0, label="spec")
            over = ds[exceeds].values
            if over.any():
                ax.plot(point[over], ds[f"p9973_{kind}"].values[over] * factor, "v", color="firebrick", ms=4,
                        label="over spec")
        ax.set_ylabel(f"terminal {kind} error ({unit})")
        ax.legend(fontsize=7, ncol=3, loc="best")
        ax.grid(alpha=0.3)
    ax = axes[2]
    shade(ax)
    ax.semilogy(point, ds.condition.values, color="k", lw=1.2, label="cond(J), 2-norm")
    ax.axhline(ds.attrs["max_condition"], color="firebrick", lw=1.0, label="near-singular threshold")
    ax.set_ylabel(f"condition of J (model {ds.attrs['model']})")
    ax.set_xlabel("path point")
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3, which="both")
    where = ds.attrs.get("evaluated_at", "o'")
    fig.suptitle(f"{ds.attrs.get('mechanism', '')}: accuracy along the path at the {where} "
                 f"(grey: not feasible, hatched: no numbers)", fontsize=9)
    fig.tight_layout()
    return fig
