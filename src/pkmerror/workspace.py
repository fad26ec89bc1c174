"""Reachable workspace by the "sliced partition" search (model.md §8 [A7]).

The free coordinates (z, psi, theta) are cut into z slices.  In each slice the boundary of the
feasible set is found along polar rays in the (psi, theta) plane, ray k along
``(cos phi_k, sin phi_k)`` with ``phi_k = 2 pi k / rays``, by bisection on the feasibility of the
inverse kinematics (real solution, stroke, passive joint limits; model.md §1) in ``[0, cap]``.
Each slice is assumed star-shaped about psi = theta = 0; that assumption is checked, and a slice
whose centre is infeasible or a ray with an infeasible point inside its boundary is reported
(flag and warning), never silently mis-measured.

The volume is ``V = sum_slices dz * 1/2 sum_k rho_k^2 dphi`` (mm rad^2).  The sample poses are the
nodes of a (psi, theta) grid inside the boundary (linear interpolation of rho between neighbouring
rays, a node on the boundary counts as inside) that are themselves feasible.

Every ray of every slice is bisected at once: a Python loop runs only over the bisection steps.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors_base import InputError
from .kinematics import inverse_kinematics

__all__ = ["Workspace", "WorkspaceWarning", "reachable_workspace", "slice_centres", "grid_nodes"]

#: Fractions of the boundary radius at which the star-shape assumption is checked on every ray.
_STAR_CHECK_FRACTIONS = np.linspace(0.0, 1.0, 17)[1:-1]


class WorkspaceWarning(UserWarning):
    """A slice is not star-shaped about psi = theta = 0: its area is not measured correctly."""


@dataclass(frozen=True, eq=False)
class Workspace:
    """Result of :func:`reachable_workspace`.

    Attributes
    ----------
    poses : (N, 3)                   sample poses (z mm, psi rad, theta rad), slice by slice,
                                     psi-major then theta within a slice
    pose_slice : (N,) int            the slice each sample pose belongs to
    volume : float                   mm rad^2
    z_slices : (n_slices,)           slice centres, mm
    ray_angles : (rays,)             polar angles phi_k of the rays in the (psi, theta) plane, rad
    boundary : (n_slices, rays)      boundary radius rho_k along each ray, rad (feasible end)
    capped : (n_slices, rays) bool   the ray is feasible up to the cap (boundary = cap)
    slice_areas : (n_slices,)        1/2 sum_k rho_k^2 dphi, rad^2
    centre_feasible : (n_slices,) bool   psi = theta = 0 is feasible (else boundary 0, area 0)
    star_violation : (n_slices, rays) bool   an infeasible point was found inside the boundary
    settings : dict                  the search settings (slices, slice_width mm, rays, cap_deg,
                                     grid_step_deg, bisection_tol rad)
    head : str                       preset name
    preset_hash : str                :meth:`Mechanism.preset_hash` of the head searched
    """

    poses: np.ndarray
    pose_slice: np.ndarray
    volume: float
    z_slices: np.ndarray
    ray_angles: np.ndarray
    boundary: np.ndarray
    capped: np.ndarray
    slice_areas: np.ndarray
    centre_feasible: np.ndarray
    star_violation: np.ndarray
    settings: dict = field(default_factory=dict)
    head: str = ""
    preset_hash: str = ""
    preset_toml: str = field(default="", repr=False)

    @property
    def n_poses(self) -> int:
        return int(self.poses.shape[0])

    @property
    def slice_width(self) -> float:
        """Slice width dz, mm."""
        return float(self.settings["slice_width"])

    @property
    def mid_slice(self) -> int:
        """Index of the slice nearest the middle of the searched z range."""
        return int(np.argmin(np.abs(self.z_slices - 0.5 * (self.z_slices[0] + self.z_slices[-1]))))

    @property
    def star_shaped(self) -> bool:
        """True when every slice centre is feasible and no ray failed the star-shape check."""
        return bool(np.all(self.centre_feasible) and not np.any(self.star_violation))

    def boundary_along(self, direction) -> np.ndarray:
        """Boundary radius (rad) of every slice in the polar direction(s) ``direction`` (rad),
        linearly interpolated between neighbouring rays: shape (n_slices, *direction.shape)."""
        return _interpolate_boundary(self.boundary, np.asarray(direction, dtype=float))

    def to_dataset(self):
        """The workspace as an ``xarray.Dataset`` (dims ``slice``, ``ray``, ``pose``; units in attrs)."""
        import xarray as xr

        ds = xr.Dataset(
            data_vars={
                "boundary": (("slice", "ray"), self.boundary,
                             {"units": "rad", "long_name": "boundary radius rho_k in the (psi, theta) plane"}),
                "capped": (("slice", "ray"), self.capped,
                           {"long_name": "ray feasible up to the cap (boundary = cap)"}),
                "star_violation": (("slice", "ray"), self.star_violation,
                                   {"long_name": "infeasible point found inside the boundary along the ray"}),
                "slice_area": (("slice",), self.slice_areas,
                               {"units": "rad^2", "long_name": "area of the slice in the (psi, theta) plane"}),
                "centre_feasible": (("slice",), self.centre_feasible,
                                    {"long_name": "psi = theta = 0 feasible in the slice"}),
                "z": (("pose",), self.poses[:, 0], {"units": "mm", "long_name": "sample pose z"}),
                "psi": (("pose",), self.poses[:, 1], {"units": "rad", "long_name": "sample pose psi"}),
                "theta": (("pose",), self.poses[:, 2], {"units": "rad", "long_name": "sample pose theta"}),
                "pose_slice": (("pose",), self.pose_slice, {"long_name": "slice index of the sample pose"}),
            },
            coords={
                "slice": ("slice", np.arange(self.z_slices.size)),
                "z_slice": ("slice", self.z_slices, {"units": "mm", "long_name": "slice centre"}),
                "ray": ("ray", np.arange(self.ray_angles.size)),
                "ray_angle": ("ray", self.ray_angles,
                              {"units": "rad", "long_name": "polar angle of the ray, psi = rho cos, theta = rho sin"}),
                "pose": ("pose", np.arange(self.n_poses)),
            },
            attrs={
                "title": "reachable workspace (sliced partition, model.md §8)",
                "volume": float(self.volume),
                "volume_units": "mm rad^2",
                "n_poses": self.n_poses,
                "head": self.head,
                "preset_hash": self.preset_hash,
                "preset_toml": self.preset_toml,
                "settings": json.dumps(self.settings, sort_keys=True),
                "star_shaped": int(self.star_shaped),
            },
        )
        return ds

    def save(self, path) -> Path:
        """Write :meth:`to_dataset` as netCDF; returns the path."""
        path = Path(path)
        self.to_dataset().to_netcdf(path)
        return path

    @classmethod
    def from_dataset(cls, ds) -> "Workspace":
        """Rebuild a Workspace from :meth:`to_dataset` output."""
        try:
            poses = np.stack([ds["z"].values, ds["psi"].values, ds["theta"].values], axis=-1).reshape(-1, 3)
            return cls(
                poses=poses.astype(float),
                pose_slice=ds["pose_slice"].values.astype(int),
                volume=float(ds.attrs["volume"]),
                z_slices=ds["z_slice"].values.astype(float),
                ray_angles=ds["ray_angle"].values.astype(float),
                boundary=ds["boundary"].values.astype(float),
                capped=ds["capped"].values.astype(bool),
                slice_areas=ds["slice_area"].values.astype(float),
                centre_feasible=ds["centre_feasible"].values.astype(bool),
                star_violation=ds["star_violation"].values.astype(bool),
                settings=json.loads(ds.attrs["settings"]),
                head=str(ds.attrs.get("head", "")),
                preset_hash=str(ds.attrs.get("preset_hash", "")),
                preset_toml=str(ds.attrs.get("preset_toml", "")),
            )
        except KeyError as exc:
            raise InputError(f"workspace file: missing variable or attribute {exc.args[0]!r}") from None

    @classmethod
    def load(cls, path) -> "Workspace":
        """Read a file written by :meth:`save`."""
        import xarray as xr

        path = Path(path)
        if not path.is_file():
            raise InputError(f"workspace file {path}: does not exist")
        with xr.open_dataset(path) as ds:
            return cls.from_dataset(ds.load())


def slice_centres(head, slices=15, slice_width=20.0) -> np.ndarray:
    """Slice centres (mm), ``slice_width`` apart and centred on ``head.z_home``.

    With the defaults (15 slices of 20 mm) they tile the home-pose stroke range
    z_home - 150 ... z_home + 150 of the default head: centres 380.8 ... 660.8 mm.
    """
    return head.z_home + (np.arange(slices) - 0.5 * (slices - 1)) * slice_width


def _feasible(head, z, psi, theta) -> np.ndarray:
    return inverse_kinematics(head, z, psi, theta).feasible


def _interpolate_boundary(boundary, angle):
    """rho(angle) per slice, linear in the polar angle between neighbouring rays (periodic).

    boundary (n_slices, rays); angle (...) rad -> (n_slices, ...)."""
    rays = boundary.shape[-1]
    position = np.mod(angle, 2.0 * np.pi) / (2.0 * np.pi / rays)
    lower = np.floor(position).astype(int) % rays
    fraction = position - np.floor(position)
    upper = (lower + 1) % rays
    return (1.0 - fraction) * boundary[:, lower] + fraction * boundary[:, upper]


def _check_settings(slices, slice_width, rays, cap_deg, grid_step_deg, bisection_tol):
    def is_int(v):
        return isinstance(v, (int, np.integer)) and not isinstance(v, bool)

    def finite(v):
        return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(v)

    if not is_int(slices) or slices < 1:
        raise InputError(f"slices: must be an integer >= 1, got {slices!r}")
    if not is_int(rays) or rays < 4:
        raise InputError(f"rays: must be an integer >= 4, got {rays!r}")
    if not finite(slice_width) or slice_width <= 0:
        raise InputError(f"slice_width: must be a finite length > 0 mm, got {slice_width!r}")
    if not finite(cap_deg) or not 0 < cap_deg <= 90:
        raise InputError(f"cap_deg: must be in (0, 90] deg, got {cap_deg!r}")
    if not finite(grid_step_deg) or not 0 < grid_step_deg <= cap_deg:
        raise InputError(f"grid_step_deg: must be in (0, cap_deg = {cap_deg:g}] deg, got {grid_step_deg!r}")
    if not finite(bisection_tol) or not 0 < bisection_tol < math.radians(cap_deg):
        raise InputError(f"bisection_tol: must be in (0, cap) rad, got {bisection_tol!r}")


def reachable_workspace(head, slices=15, slice_width=20.0, rays=72, cap_deg=45.0, grid_step_deg=2.0,
                        bisection_tol=1e-9, progress=False) -> Workspace:
    """The reachable workspace by the sliced-partition search (model.md §8).

    Parameters
    ----------
    head : Mechanism
    slices : int                 number of z slices (reference: 15)
    slice_width : float          dz, mm (reference: 20); slice centres are
                                 ``z_home + (k - (slices - 1) / 2) * slice_width``
    rays : int                   polar rays per slice, ray k at angle 2 pi k / rays (reference: 72)
    cap_deg : float              upper end of the bisection interval [0, cap], deg; also the half
                                 width of the sample grid (reference: 45)
    grid_step_deg : float        sample grid spacing in psi and theta, deg (reference: 2, i.e.
                                 linspace(-45, 45, 46): no node at 0)
    bisection_tol : float        final bisection interval, rad
    progress : bool              tqdm bar over the bisection steps

    Returns
    -------
    Workspace
        Boundary (n_slices, rays) rad, slice areas rad^2, volume mm rad^2 and the sample poses (N, 3).

    Warns
    -----
    WorkspaceWarning
        If a slice centre is infeasible (its boundary and area are set to 0 and flagged in
        ``centre_feasible``) or if an infeasible point lies inside a ray's boundary (flagged in
        ``star_violation``): the star-shape assumption is broken there.
    """
    _check_settings(slices, slice_width, rays, cap_deg, grid_step_deg, bisection_tol)
    slices, rays = int(slices), int(rays)
    cap = math.radians(cap_deg)
    z_slices = slice_centres(head, slices, slice_width)
    ray_angles = 2.0 * np.pi * np.arange(rays) / rays
    cos_phi, sin_phi = np.cos(ray_angles), np.sin(ray_angles)
    z_grid = np.broadcast_to(z_slices[:, None], (slices, rays))

    def feasible_at(rho):
        return _feasible(head, z_grid, rho * cos_phi, rho * sin_phi)

    centre_feasible = _feasible(head, z_slices, 0.0, 0.0)
    capped = feasible_at(np.full((slices, rays), cap)) & centre_feasible[:, None]

    # Bisection, every (slice, ray) at once; `low` stays feasible, `high` infeasible.
    low = np.where(capped, cap, 0.0)
    high = np.full((slices, rays), cap)
    open_rays = centre_feasible[:, None] & ~capped
    steps = max(0, math.ceil(math.log2(cap / bisection_tol)))
    iterator = range(steps)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc="workspace bisection", unit="step")
    for _ in iterator:
        mid = 0.5 * (low + high)
        ok = feasible_at(mid)
        low = np.where(open_rays & ok, mid, low)
        high = np.where(open_rays & ~ok, mid, high)
    boundary = np.where(centre_feasible[:, None], low, 0.0)

    # Star-shape check: the segment [0, rho_k] of every ray must be feasible.
    fractions = _STAR_CHECK_FRACTIONS[:, None, None]
    inside_ok = _feasible(head, z_grid[None], fractions * boundary * cos_phi, fractions * boundary * sin_phi)
    star_violation = ~np.all(inside_ok, axis=0) & centre_feasible[:, None]
    _warn_star(z_slices, centre_feasible, star_violation)

    dphi = 2.0 * np.pi / rays
    slice_areas = 0.5 * np.sum(boundary**2, axis=1) * dphi
    volume = float(slice_width * np.sum(slice_areas))

    poses, pose_slice = _grid_poses(head, z_slices, boundary, cap, grid_step_deg, bisection_tol)
    settings = dict(slices=slices, slice_width=float(slice_width), rays=rays, cap_deg=float(cap_deg),
                    grid_step_deg=float(grid_step_deg), bisection_tol=float(bisection_tol))
    return Workspace(poses=poses, pose_slice=pose_slice, volume=volume, z_slices=z_slices, ray_angles=ray_angles,
                     boundary=boundary, capped=capped, slice_areas=slice_areas, centre_feasible=centre_feasible,
                     star_violation=star_violation, settings=settings, head=head.name,
                     preset_hash=head.preset_hash(), preset_toml=head.preset_toml())


def grid_nodes(cap_deg, grid_step_deg) -> np.ndarray:
    """Sample grid nodes of psi and theta (rad): ``linspace(-cap, cap, round(2 cap / step) + 1)``."""
    n = max(2, int(round(2.0 * cap_deg / grid_step_deg)) + 1)
    return np.radians(np.linspace(-cap_deg, cap_deg, n))


def _grid_poses(head, z_slices, boundary, cap, grid_step_deg, bisection_tol):
    """Grid nodes inside the interpolated boundary of each slice that are feasible."""
    nodes = grid_nodes(math.degrees(cap), grid_step_deg)
    psi, theta = (g.ravel() for g in np.meshgrid(nodes, nodes, indexing="ij"))
    rho = np.hypot(psi, theta)
    rho_boundary = _interpolate_boundary(boundary, np.arctan2(theta, psi))      # (n_slices, n_nodes)
    # A node on the boundary counts as inside; the bisection leaves rho_k within tol of it.
    inside = rho[None] <= rho_boundary + bisection_tol
    slice_index, node_index = np.nonzero(inside)
    z = z_slices[slice_index]
    keep = _feasible(head, z, psi[node_index], theta[node_index])
    poses = np.stack([z[keep], psi[node_index][keep], theta[node_index][keep]], axis=-1)
    return poses.reshape(-1, 3), slice_index[keep]


def _warn_star(z_slices, centre_feasible, star_violation):
    if not np.all(centre_feasible):
        bad = ", ".join(f"{z:.1f}" for z in z_slices[~centre_feasible])
        warnings.warn(f"workspace: psi = theta = 0 is infeasible in the slices at z = {bad} mm; their area is "
                      "set to 0 (star-shape assumption broken, see Workspace.centre_feasible)",
                      WorkspaceWarning, stacklevel=3)
    if np.any(star_violation):
        rows = np.nonzero(np.any(star_violation, axis=1))[0]
        bad = ", ".join(f"{z_slices[i]:.1f}" for i in rows)
        warnings.warn(f"workspace: {int(star_violation.sum())} rays have an infeasible point inside their boundary "
                      f"(slices at z = {bad} mm); star-shape assumption broken, see Workspace.star_violation",
                      WorkspaceWarning, stacklevel=3)
