"""Accuracy synthesis: tolerance allocation by convex optimisation (beyond the paper; issue 7).

The paper names the design loop -- dimensioning, accuracy synthesis, calibration -- and does only
the analysis.  This module does the synthesis on the same engine.  With the source errors
independent and ``N(0, (t_k / 6)^2)`` (spec README "tolerances"), the RMS terminal errors of model 4
are, at every pose p (model.md §9, the analytic route of Eqs. 17-18 applied to the whole platform)::

    RMS_lin(p)^2 = sum_k (t_k / 6)^2 |E_lin(p)[:, k]|^2,     RMS_ang(p)^2 likewise,

k running over the source errors and the actuator zero offsets dq_1..dq_3 (passive joint-motion
errors never reach the platform in the closed loop, model.md §6, so their tolerances stay as given).

Allocation: minimise the manufacturing cost ``sum_k c_k / t_k`` subject to ``RMS_lin(p) <= s_lin``
and ``RMS_ang(p) <= s_ang`` at every pose.  In ``x_k = log t_k`` the cost ``sum c_k e^{-x_k}`` is
convex and each constraint ``log sum_k a_pk e^{2 x_k} <= log s^2`` is a log-sum-exp, convex too: the
problem is a geometric programme with one global optimum.  It is solved by SLSQP with analytic
gradients on a growing set of poses (cutting planes: solve on the poses that can bind, check every
pose, add the violators), then polished to feasibility at every pose.

The cheapest *uniform* scaling ``t = f t_preset`` that meets the spec has the closed form
``f* = min_p min(s_lin / RMS_lin,preset(p), s_ang / RMS_ang,preset(p))`` (RMS is homogeneous of
degree 1 in t); the allocation is never worse and is reported beside it.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import numpy as np

from .errors_base import InputError

__all__ = [
    "Allocation",
    "BindingConstraint",
    "allocate_tolerances",
    "uniform_scaling",
    "rms_errors",
    "check_allocation",
    "stacked_coefficients",
    "as_poses",
    "workspace_poses",
]


# --------------------------------------------------------------------------------------------
# shared helpers (also used by calibration and globalsens)

def as_poses(poses, head=None, name: str = "poses", require_feasible: bool = True) -> np.ndarray:
    """Validate task poses: array-like (P, 3) or (3,) of (z mm, psi rad, theta rad) -> float (P, 3).

    Raises :class:`InputError` (one line) for a wrong shape, a non-finite value, or -- with ``head``
    and ``require_feasible`` -- a pose outside the feasible set (model.md §1).
    """
    try:
        arr = np.asarray(poses, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name}: must be numbers of shape (N, 3) = (z mm, psi rad, theta rad)") from None
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[-1] != 3 or arr.shape[0] == 0:
        raise InputError(f"{name}: must have shape (N, 3) = (z mm, psi rad, theta rad), got {np.shape(poses)}")
    bad = ~np.all(np.isfinite(arr), axis=-1)
    if np.any(bad):
        raise InputError(f"{name}: row {int(np.flatnonzero(bad)[0])} is not finite ({int(bad.sum())} row(s) in all)")
    if head is not None and require_feasible:
        kin = head.inverse_kinematics(arr[:, 0], arr[:, 1], arr[:, 2])
        infeasible = ~np.asarray(kin.feasible)
        if np.any(infeasible):
            i = int(np.flatnonzero(infeasible)[0])
            raise InputError(f"{name}: {int(infeasible.sum())} pose(s) infeasible, first row {i} "
                             f"(z={arr[i, 0]:g} mm, psi={arr[i, 1]:g} rad, theta={arr[i, 2]:g} rad): "
                             f"{np.asarray(kin.reason)[i]}")
    return arr


def workspace_poses(head) -> np.ndarray:
    """The grid poses (N, 3) of the reachable workspace (model.md §8, reference settings)."""
    from .workspace import reachable_workspace

    return np.asarray(reachable_workspace(head).poses, dtype=float)


def stacked_coefficients(head, poses, model: int | None = None, error_set: str = "paper68", couple_scale: float = 1.0):
    """``[E | E_q]`` at the poses: (P, 6, n + 3), rows dx..dg of o', and the column labels.

    Columns: the source errors of ``error_set`` in spec order, then dq_1..dq_3 (mm, rad).
    Raises :class:`InputError` where the model is singular at a pose (no silent NaN).
    """
    from .model import ErrorModel

    em = ErrorModel(head, model=model, error_set=error_set, couple_scale=couple_scale)
    kin = head.inverse_kinematics(poses[:, 0], poses[:, 1], poses[:, 2])
    coeffs = em.evaluate(kin)
    if not np.all(coeffs.valid):
        i = int(np.flatnonzero(~coeffs.valid)[0])
        raise InputError(f"poses: model {em.model} is singular or unreachable at {int((~coeffs.valid).sum())} pose(s), "
                         f"first row {i} (condition {coeffs.condition[i]:.3g})")
    return np.concatenate([coeffs.E, coeffs.Eq], axis=-1), tuple(em.labels) + tuple(em.offset_labels)


def rms_errors(coefficients: np.ndarray, tolerances: np.ndarray):
    """Analytic RMS terminal errors (Eqs. 17-18 on the whole platform): linear (P,) mm, angular (P,) rad.

    coefficients : (P, 6, n) ``[E | E_q]``;  tolerances : (n,) full tolerance widths (sigma = t / 6).
    """
    sigma2 = (np.asarray(tolerances, dtype=float) / 6.0) ** 2
    sq = coefficients ** 2
    return np.sqrt(sq[:, :3, :].sum(1) @ sigma2), np.sqrt(sq[:, 3:, :].sum(1) @ sigma2)


def uniform_scaling(coefficients, preset_tolerances, linear_rms_mm: float, angular_rms_rad: float) -> float:
    """Closed-form factor f* of the cheapest uniform scaling ``t = f t_preset`` meeting the spec.

    RMS is homogeneous of degree one in the tolerances, so ``f* = min_p min(s_lin / RMS_lin(p),
    s_ang / RMS_ang(p))`` evaluated with the preset tolerances.
    """
    lin, ang = rms_errors(coefficients, preset_tolerances)
    return float(min(np.min(linear_rms_mm / lin), np.min(angular_rms_rad / ang)))


# --------------------------------------------------------------------------------------------
# results

@dataclass(frozen=True)
class BindingConstraint:
    """An active RMS constraint of the allocation: at pose ``pose_index`` the ``quantity``
    ("linear" mm or "angular" rad) RMS equals the spec; ``multiplier`` is its Lagrange multiplier
    in the normalised problem (relative cost saved per unit relative loosening of log s^2)."""

    pose_index: int
    z: float
    psi: float
    theta: float
    quantity: str
    rms: float
    spec: float
    multiplier: float


@dataclass(frozen=True)
class Allocation:
    """Result of :func:`allocate_tolerances`.

    Attributes
    ----------
    tolerances : mapping label -> float
        Allocated tolerance of every source error and ``dq_1..dq_3`` (mm for dx dy dz and dq, rad for
        da db dg), full width (sigma = t / 6).
    cost : float
        ``sum_k c_k / t_k`` of the allocation (units 1/mm and 1/rad as the c_k are given).
    preset_cost, uniform_cost : float
        The cost of the preset's tolerances, and of the cheapest uniform scaling meeting the spec.
    uniform_factor : float
        f* of :func:`uniform_scaling`.
    preset : mapping label -> float
        The preset's tolerances, same labels.
    weights : mapping label -> float
        The cost weights c_k.
    groups : mapping label -> str
        The group of every label (its own label when ungrouped).
    linear_rms_mm, angular_rms_rad : float
        The spec.
    poses : (P, 3)
        The poses the spec was imposed at (z mm, psi rad, theta rad).
    rms_linear, rms_angular : (P,)
        Analytic RMS terminal errors of the allocation at every pose (mm, rad).
    binding : tuple of BindingConstraint
        Constraints active at the optimum, largest multiplier first.
    at_bounds : mapping label -> "lower" | "upper"
        Tolerances stopped by the factor bounds (e.g. errors model 4 barely sees, which the
        optimiser would loosen without limit).
    info : mapping
        Solver diagnostics: iterations, constraints used, SLSQP message, time.
    """

    tolerances: Mapping[str, float]
    cost: float
    preset_cost: float
    uniform_cost: float
    uniform_factor: float
    preset: Mapping[str, float]
    weights: Mapping[str, float]
    groups: Mapping[str, str]
    linear_rms_mm: float
    angular_rms_rad: float
    poses: np.ndarray = field(repr=False)
    rms_linear: np.ndarray = field(repr=False)
    rms_angular: np.ndarray = field(repr=False)
    binding: tuple = ()
    at_bounds: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}))
    model: int = 4
    error_set: str = "paper68"
    couple_scale: float = 1.0
    info: Mapping = field(default_factory=lambda: MappingProxyType({}), repr=False)

    @property
    def labels(self) -> tuple:
        return tuple(self.tolerances)

    @property
    def saving(self) -> float:
        """Relative cost saving against the cheapest uniform scaling, ``1 - cost / uniform_cost``."""
        return 1.0 - self.cost / self.uniform_cost

    def tolerance_set(self, head):
        """The allocation as a :class:`~pkmerror.tolerances.Tolerances` of ``head`` (per-label overrides)."""
        return head.tolerances.with_overrides(dict(self.tolerances))

    def to_dataset(self):
        """xarray Dataset: over ``error`` the allocated and preset tolerances, and over ``pose`` the RMS."""
        import xarray as xr

        labels = list(self.tolerances)
        unit = ["mm" if lbl[:2] in ("dx", "dy", "dz", "dq") else "rad" for lbl in labels]
        allocated = np.array([self.tolerances[k] for k in labels])
        preset = np.array([self.preset[k] for k in labels])
        ds = xr.Dataset(
            {
                "allocated": ("error", allocated, {"long_name": "allocated tolerance (full width, sigma = t/6)",
                                                   "units": "mm or rad (see unit)"}),
                "preset": ("error", preset, {"long_name": "preset tolerance", "units": "mm or rad (see unit)"}),
                "uniform": ("error", preset * self.uniform_factor,
                            {"long_name": "cheapest uniform scaling of the preset meeting the spec"}),
                "ratio": ("error", allocated / preset, {"long_name": "allocated / preset", "units": "1"}),
                "cost_weight": ("error", np.array([self.weights[k] for k in labels]), {"long_name": "c_k"}),
                "rms_linear": ("pose", self.rms_linear, {"units": "mm", "long_name": "analytic RMS linear error of o'"}),
                "rms_angular": ("pose", self.rms_angular, {"units": "rad", "long_name": "analytic RMS angular error"}),
            },
            coords={
                "error": labels,
                "unit": ("error", unit),
                "group": ("error", [self.groups[k] for k in labels]),
                "bound": ("error", [self.at_bounds.get(k, "") for k in labels]),
                "pose": np.arange(len(self.poses)),
                "z": ("pose", self.poses[:, 0], {"units": "mm"}),
                "psi": ("pose", self.poses[:, 1], {"units": "rad"}),
                "theta": ("pose", self.poses[:, 2], {"units": "rad"}),
            },
            attrs={
                "title": "tolerance allocation (accuracy synthesis)",
                "linear_rms_mm": self.linear_rms_mm, "angular_rms_rad": self.angular_rms_rad,
                "cost": self.cost, "preset_cost": self.preset_cost, "uniform_cost": self.uniform_cost,
                "uniform_factor": self.uniform_factor, "model": self.model, "error_set": self.error_set,
                "couple_scale_mm": self.couple_scale,
                "binding": "; ".join(f"{b.quantity}@pose{b.pose_index}" for b in self.binding),
            },
        )
        return ds


# --------------------------------------------------------------------------------------------
# the allocation

def _resolve_groups(labels, groups):
    """label -> group name; validates membership and one unit per group."""
    owner = {lbl: lbl for lbl in labels}
    if groups is None:
        return owner
    if not isinstance(groups, Mapping):
        raise InputError("groups: must be a mapping group name -> list of labels")
    seen = {}
    for name, members in groups.items():
        if isinstance(members, str) or not hasattr(members, "__iter__"):
            raise InputError(f"groups.{name}: must be a list of labels")
        members = list(members)
        if not members:
            raise InputError(f"groups.{name}: is empty")
        for lbl in members:
            if lbl not in owner:
                raise InputError(f"groups.{name}: unknown label {lbl!r} (source errors and dq_1..dq_3)")
            if lbl in seen:
                raise InputError(f"groups.{name}: label {lbl} is already in group {seen[lbl]}")
            seen[lbl] = name
            owner[lbl] = str(name)
        units = {_unit(lbl) for lbl in members}
        if len(units) > 1:
            raise InputError(f"groups.{name}: mixes mm and rad labels; one tolerance per group needs one unit")
    return owner


def _unit(label):
    return "rad" if label[:2] in ("da", "db", "dg") else "mm"


def _resolve_costs(labels, owner, cost):
    c = {lbl: 1.0 for lbl in labels}
    if cost is None:
        return c
    if not isinstance(cost, Mapping):
        raise InputError("cost: must be a mapping label or group name -> weight c_k >= 0")
    group_names = set(owner.values())
    for key, value in cost.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
            raise InputError(f"cost.{key}: must be a finite number >= 0, got {value!r}")
        if key in c:
            c[key] = float(value)
        elif key in group_names:
            for lbl in labels:
                if owner[lbl] == key:
                    c[lbl] = float(value)
        else:
            raise InputError(f"cost.{key}: unknown label or group")
    return c


def _positive(name, value):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or not math.isfinite(value) or value <= 0:
        raise InputError(f"{name}: must be a finite number > 0, got {value!r}")
    return float(value)


def allocate_tolerances(head, linear_rms_mm: float, angular_rms_rad: float, poses=None, cost=None, groups=None,
                        *, model: int | None = None, error_set: str = "paper68", couple_scale: float = 1.0,
                        factor_bounds=(1e-2, 1e2), tol: float = 1e-10, max_rounds: int = 50,
                        progress: bool = False) -> Allocation:
    """Tolerances of minimum cost ``sum_k c_k / t_k`` meeting an RMS terminal-error spec everywhere.

    Parameters
    ----------
    head : Mechanism
    linear_rms_mm, angular_rms_rad : float
        Spec: RMS linear error of o' (mm) and RMS angular error of the platform (rad), at every pose.
    poses : array-like (P, 3), optional
        Task poses (z mm, psi rad, theta rad); default the reachable workspace grid (model.md §8).
    cost : mapping, optional
        ``c_k`` by label (``dx_1_0``, ``dq_2``) or group name; default 1 for every error.  Note the
        default mixes units: 1/mm and 1/rad terms are added as numbers.
    groups : mapping name -> labels, optional
        One tolerance per group (e.g. per part); every label of a group must share a unit.
    model, error_set, couple_scale
        The error model (default the preset's: model 4 for 2pru-1prs, the physical head), ``paper68``, L = 1 mm.
    factor_bounds : (float, float)
        Each tolerance stays within these factors of its preset value, so that errors model 4 barely
        sees (e.g. da_1_2 with L = 1 mm) do not run away; labels at a bound are reported.
    tol : float
        Feasibility tolerance on the log-constraints before the final polish (which makes every pose
        feasible exactly).
    progress : bool
        tqdm bar over the cutting-plane rounds.

    Returns
    -------
    Allocation

    Examples
    --------
    >>> alloc = allocate_tolerances(head, linear_rms_mm=0.01, angular_rms_rad=1e-4)
    >>> alloc.tolerances["dx_1_0"], alloc.cost < alloc.uniform_cost
    """
    import time

    from scipy.optimize import minimize

    started = time.perf_counter()
    s_lin = _positive("linear_rms_mm", linear_rms_mm)
    s_ang = _positive("angular_rms_rad", angular_rms_rad)
    lo, hi = (float(v) for v in factor_bounds)
    if not (0 < lo <= 1 <= hi and math.isfinite(hi)):
        raise InputError(f"factor_bounds: must be (lo, hi) with 0 < lo <= 1 <= hi, got {factor_bounds!r}")
    poses = workspace_poses(head) if poses is None else as_poses(poses, head)
    coefficients, labels = stacked_coefficients(head, poses, model, error_set, couple_scale)
    owner = _resolve_groups(labels, groups)
    weights = _resolve_costs(labels, owner, cost)
    preset = head.tolerances.vector(labels)
    if np.any(preset <= 0):
        raise InputError(f"tolerances: preset tolerance of {labels[int(np.argmin(preset))]} is 0; allocation "
                         "scales the preset values, so every one must be > 0")

    # Variables: one per group.  t_k = t0_g exp(x_g) with t0_g the geometric mean of the preset values.
    group_names = list(dict.fromkeys(owner[lbl] for lbl in labels))
    index = {g: i for i, g in enumerate(group_names)}
    member = np.zeros((len(labels), len(group_names)))
    member[np.arange(len(labels)), [index[owner[lbl]] for lbl in labels]] = 1.0
    t0 = np.exp((np.log(preset) @ member) / member.sum(0))
    c = np.array([weights[lbl] for lbl in labels])
    preset_cost = float(np.sum(c / preset))
    # Objective sum_g w_g exp(-x_g) / preset_cost, w_g = sum_{k in g} c_k / t0_g.
    w = (c @ member) / t0 / preset_cost
    # Constraint rows: B[p, g] = sum_{k in g} |E(p)[:, k]|^2 t0_g^2 / (36 s^2);  g(x) = -log(B e^{2x}) >= 0.
    sq = coefficients ** 2
    B = np.concatenate([(sq[:, :3, :].sum(1) @ member) * (t0 ** 2 / (36.0 * s_lin ** 2)),
                        (sq[:, 3:, :].sum(1) @ member) * (t0 ** 2 / (36.0 * s_ang ** 2))], axis=0)
    n_poses = len(poses)

    f_star = uniform_scaling(coefficients, preset, s_lin, s_ang)
    uniform_cost = preset_cost / f_star
    # Bounds are factors of t0 (the preset value for an ungrouped label); start at the uniform
    # scaling, which is feasible.
    x_lo = np.full(len(group_names), math.log(lo))
    x_hi = np.full(len(group_names), math.log(hi))
    x0 = np.clip(np.full(len(group_names), math.log(f_star)), x_lo, x_hi)

    def all_constraints(x):
        return -np.log(B @ np.exp(2.0 * x))

    def objective(x):
        e = w * np.exp(-x)
        return e.sum(), -e

    # Initial constraint set: the worst poses of the uniform scaling per quantity, and for every
    # variable the pose where it weighs most (it is the one that can bind it).
    g0 = all_constraints(x0)
    active = set(np.argsort(g0[:n_poses])[:8]) | set(n_poses + np.argsort(g0[n_poses:])[:8])
    active |= set(np.argmax(B[:n_poses], axis=0)) | set(n_poses + np.argmax(B[n_poses:], axis=0))

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=max_rounds, desc="allocation (cutting planes)", unit="round")
    x = x0
    result = None
    rounds = 0
    for rounds in range(1, max_rounds + 1):
        rows = np.array(sorted(active))
        Bs = B[rows]

        def con(x, Bs=Bs):
            return -np.log(Bs @ np.exp(2.0 * x))

        def con_jac(x, Bs=Bs):
            terms = Bs * np.exp(2.0 * x)
            return -2.0 * terms / terms.sum(1, keepdims=True)

        result = minimize(objective, x, jac=True, method="SLSQP", bounds=list(zip(x_lo, x_hi)),
                          constraints=[{"type": "ineq", "fun": con, "jac": con_jac}],
                          options={"maxiter": 500, "ftol": 1e-13})
        x = result.x
        g = all_constraints(x)
        violated = np.flatnonzero(g < -tol)
        violated = violated[~np.isin(violated, rows)]
        if bar is not None:
            bar.update(1)
            bar.set_postfix(constraints=len(rows), violated=len(violated))
        if violated.size == 0:
            break
        worst = violated[np.argsort(g[violated])]
        active |= set(worst[:8]) | set(worst[worst < n_poses][:8]) | set(worst[worst >= n_poses][:8])
    if bar is not None:
        bar.close()
    if result is None or not np.all(np.isfinite(x)):
        raise RuntimeError("allocation: SLSQP failed")
    # Polish: a uniform shift of x moves every log-constraint by -2 delta; make all poses feasible.
    g = all_constraints(x)
    if g.min() < 0:
        x = x + 0.5 * g.min()
    t_group = t0 * np.exp(x)
    t = member @ t_group
    cost_value = float(np.sum(c / t))

    rms_lin, rms_ang = rms_errors(coefficients, t)
    g = all_constraints(x)
    # Binding constraints and their multipliers, from SLSQP's multipliers on the final active set.
    rows = np.array(sorted(active))
    multipliers = np.zeros(len(B))
    if getattr(result, "multipliers", None) is not None and len(result.multipliers) == len(rows):
        multipliers[rows] = np.asarray(result.multipliers)
    bind_rows = np.flatnonzero((g < 1e-7) | (multipliers > 1e-9))
    binding = []
    for r in bind_rows[np.argsort(-multipliers[bind_rows])]:
        p = int(r % n_poses)
        linear = r < n_poses
        binding.append(BindingConstraint(
            pose_index=p, z=float(poses[p, 0]), psi=float(poses[p, 1]), theta=float(poses[p, 2]),
            quantity="linear" if linear else "angular",
            rms=float(rms_lin[p] if linear else rms_ang[p]), spec=s_lin if linear else s_ang,
            multiplier=float(multipliers[r])))
    at_bounds = {}
    for gi, name in enumerate(group_names):
        state = "lower" if x[gi] <= x_lo[gi] + 1e-9 else "upper" if x[gi] >= x_hi[gi] - 1e-9 else ""
        if state:
            for lbl in labels:
                if owner[lbl] == name:
                    at_bounds[lbl] = state
    if cost_value > uniform_cost * (1 + 1e-9):
        warnings.warn(f"allocation: cost {cost_value:.6g} above the uniform scaling's {uniform_cost:.6g} "
                      f"(SLSQP: {result.message})", RuntimeWarning, stacklevel=2)
    return Allocation(
        tolerances=MappingProxyType(dict(zip(labels, t.tolist()))),
        cost=cost_value, preset_cost=preset_cost, uniform_cost=float(uniform_cost), uniform_factor=f_star,
        preset=MappingProxyType(dict(zip(labels, preset.tolist()))),
        weights=MappingProxyType(dict(zip(labels, c.tolist()))),
        groups=MappingProxyType(dict(owner)),
        linear_rms_mm=s_lin, angular_rms_rad=s_ang, poses=poses, rms_linear=rms_lin, rms_angular=rms_ang,
        binding=tuple(binding), at_bounds=MappingProxyType(at_bounds),
        model=head.default_model if model is None else int(model), error_set=error_set, couple_scale=float(couple_scale),
        info=MappingProxyType({"rounds": rounds, "constraints_used": len(active), "constraints_total": len(B),
                               "slsqp_message": str(result.message), "slsqp_iterations": int(result.nit),
                               "seconds": time.perf_counter() - started}),
    )


# --------------------------------------------------------------------------------------------
# checks: Monte Carlo on the first-order model and the exact perturbed mechanism

def check_allocation(head, allocation: Allocation, poses=None, samples: int = 20_000, exact_heads: int = 100,
                     seed: int = 0):
    """Check an allocation by sampling heads: Monte Carlo on the first-order model and the exact
    perturbed mechanism (model 4).

    Parameters
    ----------
    head : Mechanism
    allocation : Allocation
    poses : (P, 3), optional
        Poses to check; default the poses of the binding constraints plus up to 20 others drawn
        from the allocation's poses.
    samples : int
        Monte-Carlo heads for the first-order check (errors N(0, (t/6)^2), the allocated t).
    exact_heads : int
        Heads for the exact perturbed mechanism (:func:`pkmerror.exact.perturbed_platform`, model 4's
        least-squares closure); 0 skips it.
    seed : int

    Returns
    -------
    xarray.Dataset over ``pose``: ``rms_analytic_linear/angular``, ``rms_mc_linear/angular``,
    ``rms_exact_linear/angular``, ``within_mc`` / ``within_exact`` (fraction of heads whose error norms
    are within the spec at that pose); attrs: the fraction of exact heads within spec at every
    checked pose and the largest relative first-order vs exact deviation.
    """
    import xarray as xr

    rng = np.random.default_rng(seed)
    if poses is None:
        idx = sorted({b.pose_index for b in allocation.binding})
        others = np.setdiff1d(np.arange(len(allocation.poses)), idx)
        extra = rng.choice(others, size=min(20, others.size), replace=False) if others.size else []
        poses = allocation.poses[np.r_[np.array(idx, dtype=int), np.sort(np.asarray(extra, dtype=int))]]
    else:
        poses = as_poses(poses, head)
    coefficients, labels = stacked_coefficients(head, poses, allocation.model, allocation.error_set,
                                                allocation.couple_scale)
    t = np.array([allocation.tolerances[lbl] for lbl in labels])
    rms_lin, rms_ang = rms_errors(coefficients, t)
    s_lin, s_ang = allocation.linear_rms_mm, allocation.angular_rms_rad

    # First-order Monte Carlo, chunked over samples.
    sum_lin = np.zeros(len(poses))
    sum_ang = np.zeros(len(poses))
    inside = np.zeros(len(poses))
    done = 0
    chunk = max(1, min(samples, 2_000_000 // max(1, len(poses) * 6)))
    while done < samples:
        n = min(chunk, samples - done)
        eps = rng.standard_normal((n, len(t))) * (t / 6.0)
        twist = np.einsum("prk,nk->npr", coefficients, eps)
        lin2 = (twist[..., :3] ** 2).sum(-1)
        ang2 = (twist[..., 3:] ** 2).sum(-1)
        sum_lin += lin2.sum(0)
        sum_ang += ang2.sum(0)
        inside += ((lin2 <= s_lin ** 2) & (ang2 <= s_ang ** 2)).sum(0)
        done += n
    data = {
        "rms_analytic_linear": ("pose", rms_lin, {"units": "mm"}),
        "rms_analytic_angular": ("pose", rms_ang, {"units": "rad"}),
        "rms_mc_linear": ("pose", np.sqrt(sum_lin / samples), {"units": "mm"}),
        "rms_mc_angular": ("pose", np.sqrt(sum_ang / samples), {"units": "rad"}),
        "within_mc": ("pose", inside / samples, {"long_name": "fraction of heads with |dp| <= s_lin and |dphi| <= s_ang"}),
    }
    attrs = {"samples": samples, "seed": seed, "linear_rms_mm": s_lin, "angular_rms_rad": s_ang}
    if exact_heads:
        from .exact import perturbed_platform

        eps = rng.standard_normal((exact_heads, len(t))) * (t / 6.0)
        n_src = len(labels) - head.n_limbs
        # Every sampled head at every checked pose in one batched closed-loop solve (heads x poses).
        batch = np.broadcast_to(poses, (exact_heads,) + poses.shape)
        exact = perturbed_platform(head, batch, eps[:, None, :n_src], eps[:, None, n_src:], model=allocation.model,
                                   error_set=allocation.error_set, couple_scale=allocation.couple_scale)
        exact.raise_if_not_converged()
        twists = exact.twist
        linear_twist = np.einsum("prk,hk->hpr", coefficients, eps)
        lin2 = (twists[..., :3] ** 2).sum(-1)
        ang2 = (twists[..., 3:] ** 2).sum(-1)
        ok = (lin2 <= s_lin ** 2) & (ang2 <= s_ang ** 2)
        data["rms_exact_linear"] = ("pose", np.sqrt(lin2.mean(0)), {"units": "mm"})
        data["rms_exact_angular"] = ("pose", np.sqrt(ang2.mean(0)), {"units": "rad"})
        data["within_exact"] = ("pose", ok.mean(0), {"long_name": "fraction of exact heads within spec"})
        attrs["exact_heads"] = exact_heads
        attrs["exact_heads_within_everywhere"] = float(np.all(ok, axis=1).mean())
        attrs["exact_vs_linear_max_relative"] = float(
            np.max(np.linalg.norm(twists - linear_twist, axis=-1) / np.linalg.norm(linear_twist, axis=-1)))
    return xr.Dataset(data, coords={"pose": np.arange(len(poses)), "z": ("pose", poses[:, 0], {"units": "mm"}),
                                    "psi": ("pose", poses[:, 1], {"units": "rad"}),
                                    "theta": ("pose", poses[:, 2], {"units": "rad"})}, attrs=attrs)


# --------------------------------------------------------------------------------------------
# the optional report section of ``pkmerror analyze`` (issue 7 item 4): ``--allocate SPEC``

#: parameters of the "allocate" section beside the spec: heads of the Monte-Carlo and exact checks
ALLOCATE_SECTION_DEFAULTS = {"check_samples": 20_000, "exact_heads": 400, "check_poses": 20}


def allocation_spec(text: str, name: str = "--allocate") -> tuple:
    """Parse an allocation spec ``"LINEAR_MM,ANGULAR_RAD"`` (e.g. ``"0.01,1e-4"``) -> (mm, rad).

    Raises :class:`InputError` (one line naming ``name``) unless both are finite numbers > 0.
    """
    parts = str(text).split(",")
    usage = f"{name}: must be LINEAR_MM,ANGULAR_RAD (RMS linear error mm, RMS angular error rad, e.g. 0.01,1e-4)"
    if len(parts) != 2:
        raise InputError(f"{usage}, got {text!r}")
    values = []
    for part, what in zip(parts, ("LINEAR_MM", "ANGULAR_RAD")):
        try:
            value = float(part)
        except ValueError:
            raise InputError(f"{usage}; {what} {part.strip()!r} is not a number") from None
        if not math.isfinite(value) or value <= 0:
            raise InputError(f"{usage}; {what} must be finite and > 0, got {part.strip()}")
        values.append(value)
    return tuple(values)


def _section_params(params: dict) -> dict:
    """Validated parameters of the "allocate" section (the spec is required)."""
    unknown = sorted(set(params) - {"linear_rms_mm", "angular_rms_rad", *ALLOCATE_SECTION_DEFAULTS})
    if unknown:
        raise InputError(f"section allocate: unknown parameter {unknown[0]} (allowed: linear_rms_mm, angular_rms_rad, "
                         f"{', '.join(ALLOCATE_SECTION_DEFAULTS)})")
    if "linear_rms_mm" not in params or "angular_rms_rad" not in params:
        raise InputError("section allocate: needs the spec linear_rms_mm and angular_rms_rad "
                         "(command line: --allocate LINEAR_MM,ANGULAR_RAD, e.g. --allocate 0.01,1e-4)")
    out = {"linear_rms_mm": _positive("section allocate: linear_rms_mm", params["linear_rms_mm"]),
           "angular_rms_rad": _positive("section allocate: angular_rms_rad", params["angular_rms_rad"])}
    for key, default in ALLOCATE_SECTION_DEFAULTS.items():
        value = params.get(key, default)
        low = 1 if key == "check_poses" else 0
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise InputError(f"section allocate: {key} must be an integer >= {low}, got {value!r}")
        out[key] = int(value)
    if 0 < out["check_samples"] < 100:
        raise InputError(f"section allocate: check_samples must be 0 (no check) or >= 100, got {out['check_samples']}")
    return out


def _section_compute(ctx):
    """Allocate on the study's poses (the workspace grid, or the poses given to ``Study.run``).

    The error model is the study's propagation model with its error set and couple scale; E is
    evaluated again by :func:`allocate_tolerances` (its API takes poses, not coefficients: ~0.5 s on
    the 13534 workspace poses).
    """
    import xarray as xr

    from .study import _spread_subset

    params = ctx.settings["section_params"]["allocate"]
    settings = ctx.settings
    alloc = allocate_tolerances(ctx.head, params["linear_rms_mm"], params["angular_rms_rad"], poses=ctx.poses,
                                model=ctx.propagation_model, error_set=settings["error_set"],
                                couple_scale=settings["couple_scale"], progress=ctx.progress)
    labels = list(alloc.tolerances)
    allocated = np.array([alloc.tolerances[k] for k in labels])
    preset = np.array([alloc.preset[k] for k in labels])
    data = {
        "allocate_tolerance": ("allocated", allocated,
                               {"long_name": "allocated tolerance (full width, sigma = t/6)", "units": "mm or rad (allocated_unit)"}),
        "allocate_preset_tolerance": ("allocated", preset, {"long_name": "preset tolerance (full width)",
                                                              "units": "mm or rad (allocated_unit)"}),
        "allocate_uniform_tolerance": ("allocated", preset * alloc.uniform_factor,
                                       {"long_name": "cheapest uniform scaling of the preset meeting the spec",
                                        "units": "mm or rad (allocated_unit)"}),
        "allocate_cost_weight": ("allocated", np.array([alloc.weights[k] for k in labels]),
                                 {"long_name": "cost weight c_k of sum c_k / t_k"}),
        "allocate_rms_linear": ("pose", alloc.rms_linear,
                                {"units": "mm", "long_name": "analytic RMS linear error of o' with the allocated tolerances"}),
        "allocate_rms_angular": ("pose", alloc.rms_angular,
                                 {"units": "rad", "long_name": "analytic RMS angular error with the allocated tolerances"}),
    }
    coords = {
        "pose": ("pose", np.arange(len(ctx.poses))),
        "allocated": ("allocated", labels, {"long_name": "allocated label: source errors, then dq_1..dq_3"}),
        "allocated_unit": ("allocated", [_unit(k) for k in labels]),
        "allocated_bound": ("allocated", [alloc.at_bounds.get(k, "none") for k in labels],
                            {"long_name": "stopped by the factor bounds (lower, upper) or none"}),
    }
    if alloc.binding:
        data.update({
            "allocate_binding_pose": ("allocate_binding", np.array([b.pose_index for b in alloc.binding]),
                                      {"long_name": "index into pose of a binding constraint"}),
            "allocate_binding_quantity": ("allocate_binding", [b.quantity for b in alloc.binding],
                                          {"long_name": "linear (mm) or angular (rad) RMS"}),
            "allocate_binding_rms": ("allocate_binding", np.array([b.rms for b in alloc.binding]),
                                     {"units": "mm or rad (allocate_binding_quantity)"}),
            "allocate_binding_multiplier": ("allocate_binding", np.array([b.multiplier for b in alloc.binding]),
                                            {"long_name": "Lagrange multiplier (normalised problem)"}),
        })
    attrs = {
        "allocate_linear_rms_mm": alloc.linear_rms_mm, "allocate_angular_rms_rad": alloc.angular_rms_rad,
        "allocate_cost": alloc.cost, "allocate_preset_cost": alloc.preset_cost,
        "allocate_uniform_cost": alloc.uniform_cost, "allocate_uniform_factor": alloc.uniform_factor,
        "allocate_saving": alloc.saving, "allocate_model": alloc.model,
        "allocate_cost_definition": "sum_k c_k / t_k, c_k = 1 (1/mm and 1/rad terms added as numbers)",
        "allocate_seconds": float(alloc.info["seconds"]), "allocate_rounds": int(alloc.info["rounds"]),
    }
    if params["check_samples"]:
        # Sampled heads at the binding poses and at poses spread over the study's poses.
        index = np.unique(np.r_[np.array([b.pose_index for b in alloc.binding], dtype=int),
                                _spread_subset(len(ctx.poses), params["check_poses"])])
        check = check_allocation(ctx.head, alloc, poses=ctx.poses[index], samples=params["check_samples"],
                                 exact_heads=params["exact_heads"], seed=ctx.seed)
        coords["allocate_check_pose_index"] = ("allocate_check", index,
                                               {"long_name": "index into pose of the check poses"})
        for name, var in check.data_vars.items():
            data[f"allocate_check_{name}"] = ("allocate_check", var.values, dict(var.attrs))
        attrs.update({f"allocate_check_{k}": v for k, v in check.attrs.items()
                      if k in ("samples", "exact_heads", "exact_heads_within_everywhere", "exact_vs_linear_max_relative")})
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _section_pose_text(ds, index) -> str:
    return (f"pose {int(index)} (z {float(ds['z'][index]):.1f} mm, psi {math.degrees(float(ds['psi'][index])):.1f} deg, "
            f"theta {math.degrees(float(ds['theta'][index])):.1f} deg)")


def _section_render(ds) -> str:
    """The section's summary from the result Dataset: spec, cost against uniform scaling, binding poses."""
    from .report import html

    a = ds.attrs
    parts = [html.paragraph(
        f"Tolerances of least cost sum c_k/t_k (c_k = 1) such that the analytic RMS terminal error of model "
        f"{a['allocate_model']} stays within {a['allocate_linear_rms_mm']:g} mm (linear) and "
        f"{a['allocate_angular_rms_rad']:g} rad (angular) at all {ds.sizes['pose']} study poses; the 68 source "
        "errors and the actuator zero offsets dq_1..dq_3 are allocated, passive joint-motion tolerances stay as given.")]
    parts.append(html.definition_list([
        ("cost, allocated", f"{a['allocate_cost']:.6g}"),
        ("cost, cheapest uniform scaling", f"{a['allocate_uniform_cost']:.6g} (factor {a['allocate_uniform_factor']:.4g} "
                                           "x every preset tolerance)"),
        ("cost, preset", f"{a['allocate_preset_cost']:.6g}"),
        ("saving vs uniform scaling", f"{100 * a['allocate_saving']:.1f} %"),
        ("max RMS with the allocation", f"linear {float(ds['allocate_rms_linear'].max()):.4g} mm, angular "
                                        f"{float(ds['allocate_rms_angular'].max()):.4g} rad"),
        ("at the factor bounds", ", ".join(str(k) for k, b in zip(ds["allocated"].values, ds["allocated_bound"].values)
                                           if b != "none") or "none"),
    ]))
    if "allocate_binding_pose" in ds:
        items = [f"{q} at {_section_pose_text(ds, p)}, multiplier {m:.3g}" for p, q, m in zip(
            ds["allocate_binding_pose"].values, ds["allocate_binding_quantity"].values,
            ds["allocate_binding_multiplier"].values)]
        parts.append(html.paragraph("Binding constraints: " + "; ".join(items) + "."))
    if "allocate_check_rms_mc_linear" in ds:
        text = (f"Check with {a['allocate_check_samples']} Monte-Carlo heads (first-order) at "
                f"{ds.sizes['allocate_check']} poses (the binding ones and spread ones): max RMS / spec linear "
                f"{float(ds['allocate_check_rms_mc_linear'].max()) / a['allocate_linear_rms_mm']:.4f}, angular "
                f"{float(ds['allocate_check_rms_mc_angular'].max()) / a['allocate_angular_rms_rad']:.4f}.")
        if "allocate_check_rms_exact_linear" in ds:
            text += (f" Exact perturbed mechanism, {a['allocate_check_exact_heads']} heads: max RMS / spec linear "
                     f"{float(ds['allocate_check_rms_exact_linear'].max()) / a['allocate_linear_rms_mm']:.4f}, angular "
                     f"{float(ds['allocate_check_rms_exact_angular'].max()) / a['allocate_angular_rms_rad']:.4f}; "
                     f"max |exact - first order| / |first order| {a['allocate_check_exact_vs_linear_max_relative']:.3g}, "
                     f"so a ratio above 1 there is the sampling error of an RMS over {a['allocate_check_exact_heads']} "
                     f"heads (standard error up to {100 / math.sqrt(2 * a['allocate_check_exact_heads']):.0f} % per pose), not "
                     f"nonlinearity. Heads within the spec at every checked pose: "
                     f"{100 * a['allocate_check_exact_heads_within_everywhere']:.0f} %; the spec is on the RMS, so a "
                     "single head exceeds it at some pose with a fair probability.")
        parts.append(html.paragraph(text, "meta"))
    return "".join(parts)


def _section_figures(ds) -> dict:
    from .plots.beyond import allocation_figure

    fig = allocation_figure(ds["allocated"].values, ds["allocated_unit"].values, ds["allocate_preset_tolerance"].values,
                            ds["allocate_tolerance"].values, uniform=ds["allocate_uniform_tolerance"].values,
                            bound=ds["allocated_bound"].values)
    caption = (f"Allocated tolerance (blue) beside the preset's (grey) for every source error and actuator offset, "
               f"log scale, full widths (sigma = t/6); red ticks: the cheapest uniform scaling of the preset "
               f"(factor {ds.attrs['allocate_uniform_factor']:.4g}) meeting RMS {ds.attrs['allocate_linear_rms_mm']:g} mm / "
               f"{ds.attrs['allocate_angular_rms_rad']:g} rad; ^: at the factor bound")
    return {"allocate_tolerances": (fig, caption)}


def _section_tables(ds) -> dict:
    import pandas as pd

    frame = pd.DataFrame({
        "unit": ds["allocated_unit"].values.astype(str),
        "preset": ds["allocate_preset_tolerance"].values,
        "uniform scaling": ds["allocate_uniform_tolerance"].values,
        "allocated": ds["allocate_tolerance"].values,
        "allocated / preset": ds["allocate_tolerance"].values / ds["allocate_preset_tolerance"].values,
        "bound": ds["allocated_bound"].values.astype(str),
    }, index=pd.Index(ds["allocated"].values.astype(str), name="label"))
    out = {"allocate_tolerances": (frame, "Allocated tolerances beside the preset's and the cheapest uniform "
                                          "scaling (full widths, mm or rad)")}
    if "allocate_binding_pose" in ds:
        pose = ds["allocate_binding_pose"].values
        out["allocate_binding"] = (pd.DataFrame({
            "pose": pose, "z mm": ds["z"].values[pose], "psi deg": np.degrees(ds["psi"].values[pose]),
            "theta deg": np.degrees(ds["theta"].values[pose]),
            "quantity": ds["allocate_binding_quantity"].values.astype(str),
            "RMS": ds["allocate_binding_rms"].values, "multiplier": ds["allocate_binding_multiplier"].values,
        }, index=pd.RangeIndex(len(pose), name="constraint")), "Binding constraints of the allocation (RMS = spec)")
    return out


def report_section():
    """The "allocate" section of ``pkmerror analyze`` (:class:`pkmerror.study.Section`).

    Parameters (``Study.run(sections=[("allocate", {...})])``): ``linear_rms_mm``, ``angular_rms_rad``
    (required), ``check_samples`` (Monte-Carlo heads of the check, 0 skips it), ``exact_heads``,
    ``check_poses`` (spread poses of the check beside the binding ones); see
    :data:`ALLOCATE_SECTION_DEFAULTS`.  Result variables are prefixed ``allocate_`` (dims
    ``allocated``, ``allocate_binding``, ``allocate_check``).
    """
    from .study import Section

    return Section("allocate", "Tolerance allocation (accuracy synthesis)", _section_compute, render=_section_render,
                   figures=_section_figures, tables=_section_tables, check=_section_params)
