"""Sensitivity of the platform error to each source error, and identifiability (Eqs. 15, 16; Table 4).

Local sensitivity coefficients of source error n at a pose (Eq. 15)::

    mu_p,n = || E[dx, dy, dz ; n] ||      mm/mm (position error) or mm/rad (orientation error)
    mu_o,n = || E[da, db, dg ; n] ||      rad/mm                  or rad/rad

Volumetric indices (Eq. 16) are their means over the sample poses of the reachable workspace (a
uniform (z, psi, theta) grid, model.md §8), so ``mean`` stands for ``integral over V / V``.

Identifiability (the paper's Table 4) is read from the matrix that stacks E over the workspace
(rows: poses x 6, columns: errors).  So that millimetres and radians mix sensibly, it is made
dimensionless with one characteristic length ``L_c`` (default: the platform radius rb)::

    S = diag(1, 1, 1, L_c, L_c, L_c) . E . diag(c_n),   c_n = 1 (mm errors) or 1 / L_c (rad errors)

i.e. rotations are measured as the displacement they cause at the distance L_c.  On S, with the
relative tolerance ``tol`` (default 1e-9):

* an error has **zero sensitivity** in a model when ``max_poses |S[:, n]| <= tol * max_{poses, m} |S[:, m]|``
  (both mu_p and mu_o vanish over the whole workspace);
* an error's columns are **identical in all models** when ``max_poses |S_k[:, n] - S_1[:, n]| <= tol *
  max_{k, poses} |S_k[:, n]|`` for every model k;
* two non-zero errors are **duplicates** (exact parameter redundancy) when their stacked unit columns
  agree up to sign: ``min(|s_a - s_b|, |s_a + s_b|) <= tol`` with ``s = S[:, n] / |S[:, n]|``;
* the **numeric rank** is the number of singular values of the stacked S above ``rank_tol * sigma_max``
  (default 1e-12: round-off is ~1e-16 sigma_max, while the smallest genuine singular value, model 4 with
  the default couple weight L = 1 mm, is ~1e-8 sigma_max).  The columns a pivoted QR leaves after the
  rank are reported as ``dependent``: each is a combination of the columns before it.

Zero tests, duplicates and the exact rank do not depend on L_c (row scaling is invertible, column
scaling does not change directions); only the rounding threshold of the numeric rank does.

The stacked matrix is never formed: it is reduced chunk by chunk to its n x n triangular factor R
(TSQR), which has the same column norms, column differences and singular values.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import xarray as xr

from .errors_base import InputError

__all__ = [
    "sensitivity_norms",
    "local_sensitivity",
    "sensitivity",
    "volumetric_indices",
    "identifiability",
    "Identifiability",
    "IdentifiabilityAccumulator",
    "analyze_sensitivity",
    "SensitivityAnalysis",
    "error_units",
    "DEFAULT_TOL",
    "DEFAULT_RANK_TOL",
]

DEFAULT_TOL = 1e-9
DEFAULT_RANK_TOL = 1e-12
_POSITION_ROWS = slice(0, 3)     # dx dy dz of E
_ORIENTATION_ROWS = slice(3, 6)  # da db dg of E


# --------------------------------------------------------------------------------------------
# Local and volumetric sensitivity (Eqs. 15, 16)
# --------------------------------------------------------------------------------------------

def error_units(labels) -> np.ndarray:
    """Unit of each source error from its label: "mm" for dx dy dz, "rad" for da db dg; shape (n,)."""
    units = []
    for label in labels:
        component = str(label).split("_", 1)[0]
        if component in ("dx", "dy", "dz"):
            units.append("mm")
        elif component in ("da", "db", "dg"):
            units.append("rad")
        else:
            raise InputError(f"labels: {label!r} is not a source-error label like 'dx_1_0'")
    return np.array(units)


def sensitivity_norms(coefficients):
    """Local sensitivity coefficients (Eq. 15) of an error coefficient matrix.

    Parameters
    ----------
    coefficients : array-like, shape (..., 6, n)
        E with rows dx dy dz da db dg of o' (mm and rad per unit error).

    Returns
    -------
    mu_p, mu_o : ndarray, shape (..., n)
        ``|E[dx..dz, n]|`` (mm per mm or mm per rad) and ``|E[da..dg, n]|`` (rad per mm or rad per rad).
    """
    E = np.asarray(coefficients, dtype=float)
    if E.ndim < 2 or E.shape[-2] != 6:
        raise InputError(f"coefficients: must have shape (..., 6, n), got {E.shape}")
    return (np.linalg.norm(E[..., _POSITION_ROWS, :], axis=-2),
            np.linalg.norm(E[..., _ORIENTATION_ROWS, :], axis=-2))


def _error_coords(labels):
    labels = [str(x) for x in labels]
    units = error_units(labels)
    rad = units == "rad"
    return {
        "error": ("error", labels),
        "number": ("error", np.arange(1, len(labels) + 1)),
        "error_unit": ("error", units),
        "kind": ("error", np.where(rad, "orientation", "position")),
        "mu_p_unit": ("error", np.where(rad, "mm/rad", "mm/mm")),
        "mu_o_unit": ("error", np.where(rad, "rad/rad", "rad/mm")),
    }


_MU_ATTRS = {
    "mu_p": {"long_name": "position sensitivity |E[dx,dy,dz; n]| (Eq. 15)",
             "units": "mm/mm for position errors, mm/rad for orientation errors (see coordinate mu_p_unit)"},
    "mu_o": {"long_name": "orientation sensitivity |E[da,db,dg; n]| (Eq. 15)",
             "units": "rad/mm for position errors, rad/rad for orientation errors (see coordinate mu_o_unit)"},
}


def _check_models(coefficients_by_model, labels):
    if not coefficients_by_model:
        raise InputError("coefficients_by_model: needs at least one model")
    n = len(labels)
    arrays = {}
    n_poses = None
    for model, E in coefficients_by_model.items():
        E = np.asarray(E, dtype=float)
        if E.ndim != 3 or E.shape[1] != 6 or E.shape[2] != n:
            raise InputError(f"coefficients_by_model[{model}]: must have shape (N, 6, {n}), got {E.shape}")
        if n_poses is not None and E.shape[0] != n_poses:
            raise InputError(f"coefficients_by_model[{model}]: {E.shape[0]} poses, the others have {n_poses}")
        n_poses = E.shape[0]
        arrays[int(model)] = E
    return arrays, n_poses


def local_sensitivity(coefficients_by_model, labels, poses=None) -> xr.Dataset:
    """Local sensitivity coefficients (Eq. 15) of every model, pose and error.

    Parameters
    ----------
    coefficients_by_model : dict int -> array (N, 6, n)
        E of each model at the same N poses (rows dx..dg, columns in label order); NaN marks a pose
        where the model is undefined (``valid`` is then False).
    labels : sequence of str, length n
        Source-error labels (``dx_1_0`` ...).
    poses : array (N, 3), optional
        (z mm, psi rad, theta rad), stored as coordinates.

    Returns
    -------
    xarray.Dataset
        ``mu_p``, ``mu_o`` (model, pose, error) and ``valid`` (model, pose); coordinates ``error_unit``,
        ``kind``, ``mu_p_unit``, ``mu_o_unit`` per error.
    """
    arrays, n_poses = _check_models(coefficients_by_model, labels)
    models = sorted(arrays)
    mu = [sensitivity_norms(arrays[m]) for m in models]
    mu_p = np.stack([p for p, _ in mu])
    mu_o = np.stack([o for _, o in mu])
    valid = np.stack([np.all(np.isfinite(arrays[m]), axis=(-2, -1)) for m in models])
    return _mu_dataset(models, labels, mu_p, mu_o, valid, poses, n_poses)


def _mu_dataset(models, labels, mu_p, mu_o, valid, poses, n_poses, extra=None):
    coords = {"model": ("model", np.asarray(models, dtype=int)), "pose": ("pose", np.arange(n_poses))}
    coords.update(_error_coords(labels))
    if poses is not None:
        poses = np.asarray(poses, dtype=float)
        if poses.shape != (n_poses, 3):
            raise InputError(f"poses: must have shape ({n_poses}, 3), got {poses.shape}")
        coords["z"] = ("pose", poses[:, 0], {"units": "mm"})
        coords["psi"] = ("pose", poses[:, 1], {"units": "rad"})
        coords["theta"] = ("pose", poses[:, 2], {"units": "rad"})
    data = {
        "mu_p": (("model", "pose", "error"), mu_p, _MU_ATTRS["mu_p"]),
        "mu_o": (("model", "pose", "error"), mu_o, _MU_ATTRS["mu_o"]),
        "valid": (("model", "pose"), valid,
                  {"long_name": "E defined: real IK and J not singular (mu is NaN where False)"}),
    }
    if extra:
        data.update(extra)
    return xr.Dataset(data, coords=coords, attrs={"description": "local sensitivity coefficients, Eq. 15"})


def volumetric_indices(ds: xr.Dataset) -> xr.Dataset:
    """Volumetric sensitivity indices (Eq. 16): the mean of mu_p and mu_o over the valid poses.

    Parameters
    ----------
    ds : xarray.Dataset
        From :func:`local_sensitivity` or :func:`sensitivity`: ``mu_p``, ``mu_o`` (model, pose, error)
        and ``valid`` (model, pose).

    Returns
    -------
    xarray.Dataset
        ``mu_p``, ``mu_o`` (model, error) and ``n_poses`` (model), the number of poses averaged.
    """
    for name in ("mu_p", "mu_o"):
        if name not in ds:
            raise InputError(f"ds: needs variable {name!r} (model, pose, error)")
    valid = ds["valid"] if "valid" in ds else np.isfinite(ds["mu_p"]).all("error")
    n_valid = valid.sum("pose")
    if np.any(n_valid.values == 0):
        bad = ds["model"].values[n_valid.values == 0]
        raise InputError(f"ds: model(s) {', '.join(map(str, bad))} have no valid pose to average over")
    out = {}
    for name in ("mu_p", "mu_o"):
        # Eq. 16 on a uniform grid: integral over V / V = mean over the grid poses.
        mean = ds[name].where(valid).sum("pose") / n_valid
        out[name] = mean.assign_attrs(long_name=f"volumetric {name} (Eq. 16): mean over the workspace poses",
                                      units=ds[name].attrs.get("units", ""))
    out["n_poses"] = n_valid.assign_attrs(long_name="poses averaged (valid poses)")
    coords = {k: v for k, v in ds.coords.items() if "pose" not in v.dims}
    return xr.Dataset(out, coords=coords, attrs={"description": "volumetric sensitivity indices, Eq. 16"})


# --------------------------------------------------------------------------------------------
# Identifiability (Table 4)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Identifiability:
    """What the stacked workspace matrices of the models reveal about each source error.

    Attributes
    ----------
    labels : tuple of str (n)          source errors
    units : tuple of str (n)           "mm" or "rad"
    models : tuple of int
    n_poses : int                      poses used (valid in every model)
    tol, rank_tol, length_scale : float   relative tolerances and the characteristic length L_c (mm)
    max_mu_p, max_mu_o : dict model -> (n,)   max over the poses of mu_p, mu_o (units per error)
    max_scaled : dict model -> (n,)    max over the poses of the dimensionless column norm |S[:, n]|
    zero : dict model -> tuple of labels      zero sensitivity over the whole workspace
    union_over : tuple of int          the models whose zero sets are united
    union_zero : tuple of labels       errors with zero sensitivity in at least one of ``union_over``
    identical_all : tuple of labels    errors whose columns are the same in every model
    model_difference : (n,)            max_k max_poses |S_k - S_first|, relative to the column's size
    duplicates : dict model -> tuple of (label_a, label_b, sign)   sign +1: S_a/|S_a| = S_b/|S_b|; -1: opposite
    duplicate_groups : dict model -> tuple of tuples of labels     connected groups of duplicates
    rank : dict model -> int           numeric rank of the stacked S
    singular_values : dict model -> (n,)   of the stacked S, descending (dimensionless)
    dependent : dict model -> tuple of labels   columns a pivoted QR places after the rank
    """

    labels: tuple
    units: tuple
    models: tuple
    n_poses: int
    tol: float
    rank_tol: float
    length_scale: float
    max_mu_p: dict
    max_mu_o: dict
    max_scaled: dict
    zero: dict
    union_over: tuple
    union_zero: tuple
    identical_all: tuple
    model_difference: np.ndarray
    duplicates: dict
    duplicate_groups: dict
    rank: dict
    singular_values: dict = field(repr=False)
    dependent: dict = field(repr=False)

    @property
    def n_errors(self) -> int:
        return len(self.labels)

    def table(self):
        """Per-error table (pandas DataFrame): one row per error, columns per model.

        ``zero_model{m}`` (bool), ``max_mu_p_model{m}``, ``max_mu_o_model{m}``, ``duplicates_model{m}``
        (";"-joined labels, "-" prefix for an opposite sign), then ``zero_union`` and ``identical_all_models``.
        """
        import pandas as pd

        union = set(self.union_zero)
        identical = set(self.identical_all)
        rows = {"number": np.arange(1, self.n_errors + 1), "label": list(self.labels), "unit": list(self.units)}
        for m in self.models:
            partners = {label: [] for label in self.labels}
            for a, b, sign in self.duplicates[m]:
                mark = "" if sign > 0 else "-"
                partners[a].append(mark + b)
                partners[b].append(mark + a)
            zero = set(self.zero[m])
            rows[f"zero_model{m}"] = [label in zero for label in self.labels]
            rows[f"max_mu_p_model{m}"] = self.max_mu_p[m]
            rows[f"max_mu_o_model{m}"] = self.max_mu_o[m]
            rows[f"duplicates_model{m}"] = [";".join(partners[label]) for label in self.labels]
        rows["zero_union"] = [label in union for label in self.labels]
        rows["identical_all_models"] = [label in identical for label in self.labels]
        return pd.DataFrame(rows)

    def summary_table(self):
        """Per-model summary (pandas DataFrame): zero-sensitivity errors, rank, duplicate groups."""
        import pandas as pd

        return pd.DataFrame({
            "model": list(self.models),
            "n_zero": [len(self.zero[m]) for m in self.models],
            "zero_sensitivity": [" ".join(self.zero[m]) or "none" for m in self.models],
            "rank": [self.rank[m] for m in self.models],
            "n_errors": [self.n_errors] * len(self.models),
            "n_duplicate_pairs": [len(self.duplicates[m]) for m in self.models],
            "duplicate_groups": ["; ".join("/".join(g) for g in self.duplicate_groups[m]) or "none"
                                 for m in self.models],
        })

    def to_csv(self, path=None) -> str:
        """Write (or return, when ``path`` is None) the per-error table as CSV."""
        text = self.table().to_csv(index=False, float_format="%.6g")
        if path is not None:
            with open(path, "w", newline="") as fh:
                fh.write(text)
        return text

    def to_markdown(self) -> str:
        """A Markdown report: tolerances, the per-model summary and the per-error table."""
        lines = [
            "# Identifiability of the source errors (Table 4)",
            "",
            f"{self.n_errors} source errors, {self.n_poses} workspace poses, "
            f"models {', '.join(map(str, self.models))}.",
            f"Stacked matrix made dimensionless with L_c = {self.length_scale:g} mm (rotations measured as the "
            f"displacement at L_c). Zero sensitivity: max over poses of the column norm <= {self.tol:g} x the "
            f"model's largest; duplicates: unit columns equal up to sign within {self.tol:g}; identical in all "
            f"models: differences <= {self.tol:g} x the column's size; numeric rank: singular values > "
            f"{self.rank_tol:g} x the largest.",
            "",
            f"Zero sensitivity in at least one of models {', '.join(map(str, self.union_over))}: "
            f"{len(self.union_zero)} errors: {' '.join(self.union_zero) or 'none'}.",
            f"Columns identical in every model: {len(self.identical_all)} errors.",
            "",
            "## Per model",
            "",
        ]
        lines += _markdown(self.summary_table())
        lines += ["", "## Per error", ""]
        table = self.table()
        for m in self.models:
            table[f"zero_model{m}"] = np.where(table[f"zero_model{m}"], "zero", "")
        table["zero_union"] = np.where(table["zero_union"], "yes", "")
        table["identical_all_models"] = np.where(table["identical_all_models"], "yes", "")
        lines += _markdown(table)
        return "\n".join(lines) + "\n"

    def __str__(self) -> str:
        lines = [f"identifiability over {self.n_poses} poses (tol {self.tol:g}, rank tol {self.rank_tol:g}, "
                 f"L_c {self.length_scale:g} mm)"]
        for m in self.models:
            lines.append(f"  model {m}: zero sensitivity {len(self.zero[m])}: {' '.join(self.zero[m]) or 'none'}; "
                         f"rank {self.rank[m]}/{self.n_errors}; {len(self.duplicates[m])} duplicate pairs")
        lines.append(f"  union over models {', '.join(map(str, self.union_over))}: {len(self.union_zero)}: "
                     f"{' '.join(self.union_zero) or 'none'}")
        lines.append(f"  identical in all models: {len(self.identical_all)}")
        return "\n".join(lines)


def _markdown(frame) -> list:
    def cell(v):
        if isinstance(v, (float, np.floating)):
            return f"{v:.4g}"
        return str(v)

    header = "| " + " | ".join(map(str, frame.columns)) + " |"
    rule = "|" + "|".join("---" for _ in frame.columns) + "|"
    return [header, rule] + ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]


class IdentifiabilityAccumulator:
    """Chunked reduction of the stacked workspace matrices to what :class:`Identifiability` needs.

    Feed it E of every model chunk by chunk (:meth:`update`), then call :meth:`result`.  Memory is
    O(n^2) per model whatever the number of poses.

    Parameters
    ----------
    labels : sequence of str (n)
    models : sequence of int
    length_scale : float
        L_c, mm (see the module docstring).
    """

    def __init__(self, labels, models, length_scale: float):
        if not (np.isfinite(length_scale) and length_scale > 0):
            raise InputError(f"length_scale: must be a positive length in mm, got {length_scale!r}")
        self.labels = tuple(str(x) for x in labels)
        self.units = error_units(self.labels)
        self.models = tuple(int(m) for m in models)
        self.length_scale = float(length_scale)
        n = len(self.labels)
        self._row_scale = np.array([1.0, 1.0, 1.0, length_scale, length_scale, length_scale])
        self._col_scale = np.where(self.units == "rad", 1.0 / length_scale, 1.0)
        self._R = {m: np.zeros((0, n)) for m in self.models}
        self._max_mu_p = {m: np.zeros(n) for m in self.models}
        self._max_mu_o = {m: np.zeros(n) for m in self.models}
        self._max_scaled = {m: np.zeros(n) for m in self.models}
        self._max_difference = np.zeros(n)
        self.n_poses = 0
        self.n_skipped = 0

    def scaled(self, E):
        """Dimensionless S = diag(1,1,1,L_c,L_c,L_c) E diag(c_n), shape (..., 6, n)."""
        return E * self._row_scale[:, None] * self._col_scale

    def update(self, coefficients_by_model):
        """Add a chunk: dict model -> E (N_c, 6, n) at the same N_c poses.  Poses where any model's E is
        not finite are skipped (counted in ``n_skipped``)."""
        arrays = {m: np.asarray(coefficients_by_model[m], dtype=float) for m in self.models}
        finite = np.ones(next(iter(arrays.values())).shape[0], dtype=bool)
        for E in arrays.values():
            finite &= np.all(np.isfinite(E), axis=(-2, -1))
        self.n_skipped += int(np.count_nonzero(~finite))
        if not np.any(finite):
            return
        self.n_poses += int(np.count_nonzero(finite))
        first = None
        for m in self.models:
            E = arrays[m][finite]
            mu_p, mu_o = sensitivity_norms(E)
            self._max_mu_p[m] = np.maximum(self._max_mu_p[m], mu_p.max(axis=0))
            self._max_mu_o[m] = np.maximum(self._max_mu_o[m], mu_o.max(axis=0))
            S = self.scaled(E)
            self._max_scaled[m] = np.maximum(self._max_scaled[m], np.linalg.norm(S, axis=-2).max(axis=0))
            if first is None:
                first = S
            else:
                self._max_difference = np.maximum(self._max_difference,
                                                   np.linalg.norm(S - first, axis=-2).max(axis=0))
            # TSQR: R of [R_prev; S_chunk] is the R of every row seen so far.
            previous = self._R[m]
            n = S.shape[-1]
            # Fortran order: LAPACK factors it in place, without a transposed copy.
            stacked = np.empty((previous.shape[0] + 6 * S.shape[0], n), order="F")
            stacked[: previous.shape[0]] = previous
            stacked[previous.shape[0]:] = S.reshape(-1, n)
            self._R[m] = _triangular_factor(stacked)

    def result(self, tol: float = DEFAULT_TOL, rank_tol: float = DEFAULT_RANK_TOL, union_over=None) -> Identifiability:
        """The :class:`Identifiability` of everything fed so far."""
        for name, value in (("tol", tol), ("rank_tol", rank_tol)):
            if not (np.isfinite(value) and 0 < value < 1):
                raise InputError(f"{name}: must be in (0, 1), got {value!r}")
        if self.n_poses == 0:
            raise InputError("identifiability: no pose where every model's E is finite")
        union_over = self.models if union_over is None else tuple(int(m) for m in union_over)
        unknown = [m for m in union_over if m not in self.models]
        if unknown:
            raise InputError(f"union_over: model(s) {unknown} not among {list(self.models)}")
        labels = np.array(self.labels)
        zero, duplicates, groups, rank, singular, dependent = {}, {}, {}, {}, {}, {}
        for m in self.models:
            is_zero = self._max_scaled[m] <= tol * self._max_scaled[m].max()
            zero[m] = _names(labels[is_zero])
            R = self._R[m]
            duplicates[m] = _duplicate_pairs(R, ~is_zero, tol, labels)
            groups[m] = _groups(duplicates[m], self.labels)
            sv = scipy.linalg.svdvals(R, check_finite=False)
            singular[m] = sv
            rank[m] = int(np.count_nonzero(sv > rank_tol * sv[0])) if sv.size and sv[0] > 0 else 0
            _, pivots = scipy.linalg.qr(R, mode="r", pivoting=True, check_finite=False)
            dependent[m] = _names(labels[pivots[rank[m]:]])
        in_union = np.zeros(len(labels), dtype=bool)
        for m in union_over:
            in_union |= np.isin(labels, zero[m])
        size = np.max(np.stack([self._max_scaled[m] for m in self.models]), axis=0)
        relative_difference = np.where(size > 0, self._max_difference / np.where(size > 0, size, 1.0), 0.0)
        identical = relative_difference <= tol
        return Identifiability(
            labels=self.labels, units=tuple(self.units), models=self.models, n_poses=self.n_poses,
            tol=float(tol), rank_tol=float(rank_tol), length_scale=self.length_scale,
            max_mu_p=dict(self._max_mu_p), max_mu_o=dict(self._max_mu_o), max_scaled=dict(self._max_scaled),
            zero=zero, union_over=union_over, union_zero=_names(labels[in_union]),
            identical_all=_names(labels[identical]), model_difference=relative_difference,
            duplicates=duplicates, duplicate_groups=groups, rank=rank, singular_values=singular,
            dependent=dependent,
        )


def _triangular_factor(matrix):
    """R (min(m, n), n) of a QR factorisation of a Fortran-ordered (m, n) matrix, which it overwrites."""
    return scipy.linalg.qr(matrix, mode="r", overwrite_a=True, check_finite=False)[0][: min(matrix.shape)]


def _names(array) -> tuple:
    return tuple(str(x) for x in array)


def _duplicate_pairs(R, nonzero, tol, labels):
    """Pairs of non-zero columns of the stacked matrix (given by its R factor) equal up to sign.

    ``|A x| = |R x|`` for every x, so distances between unit columns are read from R exactly,
    without the cancellation of a Gram matrix.
    """
    norms = np.linalg.norm(R, axis=0)
    index = np.flatnonzero(nonzero & (norms > 0))
    unit = R[:, index] / norms[index]
    minus = np.linalg.norm(unit[:, :, None] - unit[:, None, :], axis=0)
    plus = np.linalg.norm(unit[:, :, None] + unit[:, None, :], axis=0)
    same = np.triu(np.minimum(minus, plus) <= tol, 1)
    a, b = np.nonzero(same)
    return tuple((str(labels[index[i]]), str(labels[index[j]]), 1 if minus[i, j] <= plus[i, j] else -1)
                 for i, j in zip(a, b))


def _groups(pairs, labels):
    parent = {label: label for label in labels}

    def root(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b, _ in pairs:
        parent[root(b)] = root(a)
    members = {}
    for label in labels:  # label order inside and between groups
        members.setdefault(root(label), []).append(label)
    return tuple(tuple(g) for g in members.values() if len(g) > 1)


def identifiability(coefficients_by_model, labels, tol: float = DEFAULT_TOL, rank_tol: float = DEFAULT_RANK_TOL,
                    length_scale: float = 150.0, union_over=None, chunk: int = 4096) -> Identifiability:
    """Zero-sensitivity errors, duplicates and numeric rank of each model over the workspace (Table 4).

    Parameters
    ----------
    coefficients_by_model : dict int -> array (N, 6, n)
        E of each model at the same N workspace poses.  Poses where any model is not finite are left out
        (with a warning).
    labels : sequence of str (n)
    tol : float
        Relative tolerance of the zero, identical and duplicate tests (module docstring).
    rank_tol : float
        Singular values above ``rank_tol * sigma_max`` count towards the numeric rank.
    length_scale : float
        L_c, mm: rotations are weighed as the displacement they cause at this distance (default 150 mm,
        the platform radius rb of the reference head; :func:`analyze_sensitivity` passes the head's rb).
    union_over : sequence of int, optional
        Models whose zero sets are united (default: all given).  For the 2PRU-1PRS head the paper's
        statement is about models 1-3, the square ones.
    chunk : int
        Poses per reduction step.

    Returns
    -------
    Identifiability
    """
    arrays, n_poses = _check_models(coefficients_by_model, labels)
    if int(chunk) < 1:
        raise InputError(f"chunk: must be a positive number of poses, got {chunk!r}")
    acc = IdentifiabilityAccumulator(labels, sorted(arrays), length_scale)
    for start in range(0, n_poses, int(chunk)):
        acc.update({m: E[start:start + int(chunk)] for m, E in arrays.items()})
    if acc.n_skipped:
        warnings.warn(f"identifiability: {acc.n_skipped} pose(s) with non-finite E left out", stacklevel=2)
    return acc.result(tol, rank_tol, union_over)


# --------------------------------------------------------------------------------------------
# From a head and poses
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SensitivityAnalysis:
    """Result of :func:`analyze_sensitivity`.

    dataset : xarray.Dataset   mu_p, mu_o (model, pose, error); valid, condition (model, pose);
                               volumetric mu_p_volumetric, mu_o_volumetric (model, error);
                               zero_sensitivity (model, error); rank (model)
    volumetric : xarray.Dataset   :func:`volumetric_indices` of the dataset
    identifiability : Identifiability
    """

    dataset: xr.Dataset
    volumetric: xr.Dataset
    identifiability: Identifiability


def _check_poses(poses):
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise InputError(f"poses: must have shape (N, 3) of (z mm, psi rad, theta rad), got {poses.shape}")
    if poses.shape[0] == 0:
        raise InputError("poses: needs at least one pose")
    if not np.all(np.isfinite(poses)):
        raise InputError("poses: must be finite (no NaN or inf)")
    return poses


def _model_list(head, models):
    models = sorted(head.models) if models is None else [int(m) for m in models]
    bad = [m for m in models if m not in head.models]
    if bad or not models:
        raise InputError(f"models: must be among {sorted(head.models)} for {head.name}, got {models}")
    return models


def _run(head, poses, models, error_set, couple_scale, chunk, progress, accumulator=None):
    """E of every model, chunk by chunk (IK once per chunk); yields mu, validity and condition."""
    from .kinematics import inverse_kinematics
    from .model import ErrorModel

    poses = _check_poses(poses)
    models = _model_list(head, models)
    if int(chunk) < 1:
        raise InputError(f"chunk: must be a positive number of poses, got {chunk!r}")
    chunk = int(chunk)
    error_models = {m: ErrorModel(head, m, error_set, couple_scale) for m in models}
    labels = error_models[models[0]].labels
    n, N = len(labels), poses.shape[0]
    mu_p = np.empty((len(models), N, n))
    mu_o = np.empty((len(models), N, n))
    valid = np.empty((len(models), N), dtype=bool)
    condition = np.empty((len(models), N))
    starts = range(0, N, chunk)
    if progress:
        from tqdm import tqdm

        starts = tqdm(starts, desc="sensitivity", unit="chunk", total=-(-N // chunk))
    for start in starts:
        part = slice(start, min(start + chunk, N))
        kin = inverse_kinematics(head, poses[part, 0], poses[part, 1], poses[part, 2])
        chunk_E = {}
        for i, m in enumerate(models):
            coeffs = error_models[m].evaluate(kin)
            mu_p[i, part], mu_o[i, part] = sensitivity_norms(coeffs.E)
            valid[i, part] = coeffs.valid
            condition[i, part] = coeffs.condition
            chunk_E[m] = coeffs.E
        if accumulator is not None:
            accumulator.update(chunk_E)
    if not np.all(valid):
        warnings.warn(f"sensitivity: {np.count_nonzero(~valid.all(axis=0))} pose(s) unreachable or singular in "
                      "some model: mu is NaN there (see 'valid'); volumetric indices average the valid poses",
                      stacklevel=3)
    extra = {"condition": (("model", "pose"), condition,
                           {"long_name": "condition number |J|_F |J^+|_F of the weighted J", "units": "1"})}
    ds = _mu_dataset(models, labels, mu_p, mu_o, valid, poses, N, extra)
    ds.attrs.update(head=head.name, preset_hash=head.preset_hash(), error_set=error_set,
                    couple_scale=float(couple_scale), couple_scale_units="mm")
    return ds, error_models


def sensitivity(head, poses, models=None, error_set: str = "paper68", couple_scale: float = 1.0,
                chunk: int = 4096, progress: bool = False) -> xr.Dataset:
    """Local sensitivity coefficients (Eq. 15) of a head at given poses, every model.

    Parameters
    ----------
    head : Mechanism
    poses : array (N, 3)
        (z mm, psi rad, theta rad), e.g. ``reachable_workspace(head).poses``.
    models : sequence of int, optional
        Default: every model of the preset.
    error_set : {"paper68", "minimal61"}
    couple_scale : float
        L, mm: weight of the couple rows (model 4 only).
    chunk : int
        Poses per batch (bounds memory: E is (chunk, 6, n) per model).
    progress : bool
        tqdm bar over the chunks.

    Returns
    -------
    xarray.Dataset
        ``mu_p``, ``mu_o`` (model, pose, error), ``valid`` and ``condition`` (model, pose); pose
        coordinates z, psi, theta; per-error unit coordinates.  Pass it to :func:`volumetric_indices`.
    """
    ds, _ = _run(head, poses, models, error_set, couple_scale, chunk, progress)
    return ds


def analyze_sensitivity(head, poses, models=None, error_set: str = "paper68", couple_scale: float = 1.0,
                        chunk: int = 4096, progress: bool = False, tol: float = DEFAULT_TOL,
                        rank_tol: float = DEFAULT_RANK_TOL, length_scale: float | None = None) -> SensitivityAnalysis:
    """Sensitivity, volumetric indices and identifiability in one pass (E of each model computed once).

    Parameters are those of :func:`sensitivity` and :func:`identifiability`; ``length_scale`` defaults to
    the head's platform radius rb (mm).  The zero-sensitivity union is taken over the models whose J is
    square (not over-constrained), i.e. models 1-3 of the 2PRU-1PRS head.

    Returns
    -------
    SensitivityAnalysis
    """
    models = _model_list(head, models)
    length_scale = float(head.rb) if length_scale is None else float(length_scale)
    from .errors import source_errors

    acc = IdentifiabilityAccumulator(source_errors(head, error_set), models, length_scale)
    ds, error_models = _run(head, poses, models, error_set, couple_scale, chunk, progress, acc)
    square = tuple(m for m in models if not error_models[m].overconstrained) or tuple(models)
    ident = acc.result(tol, rank_tol, square)
    vol = volumetric_indices(ds)
    zero = np.array([[label in ident.zero[m] for label in ident.labels] for m in models])
    ds = ds.assign(
        mu_p_volumetric=vol["mu_p"], mu_o_volumetric=vol["mu_o"],
        zero_sensitivity=(("model", "error"), zero,
                          {"long_name": f"zero sensitivity over the workspace (relative tol {tol:g})"}),
        identical_all_models=(("error",), np.isin(ident.labels, ident.identical_all),
                              {"long_name": f"column identical in every model (relative tol {tol:g})"}),
        rank=(("model",), np.array([ident.rank[m] for m in models]),
              {"long_name": f"numeric rank of the stacked workspace matrix (rank tol {rank_tol:g})"}),
    )
    ds.attrs.update(identifiability_tol=tol, rank_tol=rank_tol, length_scale=length_scale,
                    length_scale_units="mm", union_over=list(square),
                    union_zero=" ".join(ident.union_zero))
    return SensitivityAnalysis(ds, vol, ident)
