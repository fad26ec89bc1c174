"""Global (variance-based, Sobol') sensitivity of the terminal error to the source errors (issue 7).

The paper's sensitivities (Eqs. 15-16, model.md §8) are local and per unit error: they ignore how
large each error is allowed to be.  Sobol' indices weigh each error by its distribution -- here
``N(0, (t_k / 6)^2)`` with the head's tolerances -- and split the variance of one terminal output
(a twist component dx ... dg of o', or the linear / angular error norm) among the errors:

* first-order ``S1_k = V[E(Y | e_k)] / V(Y)``; total ``ST_k = E[V(Y | e_~k)] / V(Y)``;
* for a linear output ``Y = sum_k E_jk e_k`` of independent errors both equal the closed form
  ``E_jk^2 sigma_k^2 / sum_k E_jk^2 sigma_k^2`` (returned as ``S1_closed_form``); the norms are
  not linear, and there ``ST - S1`` measures the interactions.

Sampling and estimation are SALib's (Saltelli's scheme on a scrambled Sobol' sequence,
``SALib.sample.sobol``; the Saltelli-2010 estimators ``SALib.analyze.sobol.first_order`` /
``total_order`` with bootstrap confidence intervals as in ``SALib.analyze.sobol.analyze``).  Two
things are done differently, for speed, with identical numbers:

* the Saltelli matrix is built vectorised from the same base sequence (SALib's sampler loops in
  Python over N x D x D cells, ~20 M for 71 inputs), and never materialised: the twist is linear in
  the errors, so the output on each cross-sampled matrix AB_k is ``T_A + (X_B - X_A)[:, k] E[:, k]``;
* the estimators run on all poses of a chunk at once (SALib's functions broadcast over columns).

Groups (SALib ``groups``): by limb (the limb's source errors and its dq_i), by kind (position,
orientation, actuator offset) or any mapping name -> labels.
"""

from __future__ import annotations

import warnings

import numpy as np

from .errors_base import InputError
from .synthesis import as_poses, stacked_coefficients

__all__ = ["sobol_indices", "sobol_problem", "saltelli_blocks", "OUTPUTS"]

#: terminal outputs: the twist components of o' and the linear / angular error norms
OUTPUTS = ("dx", "dy", "dz", "da", "db", "dg", "linear", "angular")
_UNITS = {"dx": "mm", "dy": "mm", "dz": "mm", "da": "rad", "db": "rad", "dg": "rad", "linear": "mm", "angular": "rad"}


def _kind(label):
    if label.startswith("dq_"):
        return "actuator_offset"
    return "orientation" if label[:2] in ("da", "db", "dg") else "position"


def _limb(label):
    return f"limb_{label.split('_')[1]}"


def _group_list(labels, groups):
    """The SALib ``groups`` list (one name per input) or None."""
    if groups is None:
        return None
    if groups == "limb":
        return [_limb(lbl) for lbl in labels]
    if groups == "kind":
        return [_kind(lbl) for lbl in labels]
    if isinstance(groups, dict):
        owner = {}
        for name, members in groups.items():
            for lbl in members:
                if lbl not in labels:
                    raise InputError(f"groups.{name}: unknown label {lbl!r}")
                if lbl in owner:
                    raise InputError(f"groups.{name}: label {lbl} is already in group {owner[lbl]}")
                owner[lbl] = str(name)
        missing = [lbl for lbl in labels if lbl not in owner]
        if missing:
            raise InputError(f"groups: every input needs a group; {missing[0]} has none ({len(missing)} in all)")
        return [owner[lbl] for lbl in labels]
    raise InputError(f"groups: must be None, 'limb', 'kind' or a mapping name -> labels, got {groups!r}")


def sobol_problem(labels, sigma, groups=None) -> dict:
    """The SALib problem: independent normal inputs ``N(0, sigma_k^2)`` named by label (mm, rad)."""
    problem = {"num_vars": len(labels), "names": list(labels),
               "bounds": [[0.0, float(s)] for s in sigma], "dists": ["norm"] * len(labels)}
    group_list = _group_list(list(labels), groups)
    if group_list is not None:
        problem["groups"] = group_list
    return problem


def saltelli_blocks(problem: dict, samples: int, seed: int, scramble: bool = True):
    """The A and B matrices of ``SALib.sample.sobol.sample(problem, samples, calc_second_order=False)``.

    Returns (X_A (N, D), X_B (N, D), membership (D, G) bool, group names): row i of SALib's
    Saltelli matrix block i is X_A[i], then for each group k X_A[i] with the group's columns from
    X_B[i], then X_B[i] -- the same numbers, scaled to the inputs' distributions by SALib.
    """
    from scipy.stats import qmc
    from SALib.util import scale_samples

    d = problem["num_vars"]
    with warnings.catch_warnings():
        # scipy warns when N is not a power of two (balance properties); SALib accepts it.
        warnings.simplefilter("ignore", UserWarning)
        base = qmc.Sobol(d=2 * d, scramble=scramble, seed=seed).random(samples)
    scaled = scale_samples(np.concatenate([base[:, :d], base[:, d:]], axis=0), dict(problem))
    group_list = problem.get("groups")
    names = list(dict.fromkeys(group_list)) if group_list else list(problem["names"])
    membership = (np.array(group_list)[:, None] == np.array(names)[None, :]) if group_list else np.eye(d, dtype=bool)
    return scaled[:samples], scaled[samples:], membership, names


def _output(twist, output):
    """(..., 6) twist dx..dg -> the named output (...)."""
    if output == "linear":
        return np.linalg.norm(twist[..., :3], axis=-1)
    if output == "angular":
        return np.linalg.norm(twist[..., 3:], axis=-1)
    return twist[..., OUTPUTS.index(output)]


def sobol_indices(head, poses, output="dz", samples: int = 4096, seed: int = 0, *, groups=None,
                  model: int | None = None, error_set: str = "paper68", couple_scale: float = 1.0,
                  include_offsets: bool = True, tolerances=None, num_resamples: int = 100,
                  conf_level: float = 0.95, progress: bool = False):
    """Sobol' first-order and total indices of terminal outputs to the source errors, per pose.

    Parameters
    ----------
    head : Mechanism
    poses : array-like (P, 3) or (3,)
        Poses (z mm, psi rad, theta rad), feasible.
    output : str or sequence of str
        One of :data:`OUTPUTS` (``"dx"`` ... ``"dg"``, ``"linear"`` = |dp| mm, ``"angular"`` = |dphi|
        rad), a list of them, or ``"all"``.  Several outputs add a leading ``output`` dimension.
    samples : int
        N of Saltelli's scheme (a power of two; N (D + 2) model evaluations).
    seed : int
        Seeds the scrambled Sobol' sequence and (``seed + 1``) the bootstrap.
    groups : None, "limb", "kind" or mapping name -> labels
        SALib groups: indices per group instead of per error (dimension ``group``).
    model, error_set, couple_scale
        The error model (default the preset's: model 4 for 2pru-1prs), paper68, L = 1 mm.
    include_offsets : bool
        Include the actuator zero offsets dq_1..dq_3 as inputs.
    tolerances : Tolerances, optional
        Default the head's; sigma = tolerance / 6.
    num_resamples, conf_level
        Bootstrap of the confidence intervals (as ``SALib.analyze.sobol.analyze``); 0 skips them.
    progress : bool
        tqdm bar over pose chunks.

    Returns
    -------
    xarray.Dataset over (pose, error) -- or (pose, group) -- with ``S1``, ``S1_conf``, ``ST``,
    ``ST_conf``; ``variance`` (pose) of the output; ``S1_mean``, ``ST_mean`` over the poses (the
    workspace means when the poses are the workspace grid); ``S1_closed_form`` for twist
    components; and, ungrouped, the volumetric indices ``mu_p`` (mm per unit) and ``mu_o`` (rad per
    unit) over the same poses (Eqs. 15-16, model.md §8) beside them.
    """
    import xarray as xr
    from SALib.analyze.sobol import first_order, total_order
    from scipy.stats import norm

    outputs = _outputs(output)
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 2:
        raise InputError(f"samples: must be an integer >= 2 (a power of two), got {samples!r}")
    if not 0 < conf_level < 1:
        raise InputError(f"conf_level: must be in (0, 1), got {conf_level!r}")
    samples = int(samples)
    poses = as_poses(poses, head)
    coefficients, labels = stacked_coefficients(head, poses, model, error_set, couple_scale)
    if not include_offsets:
        coefficients, labels = coefficients[..., : -head.n_limbs], labels[: -head.n_limbs]
    tol = head.tolerances if tolerances is None else tolerances
    sigma = tol.sigma(labels)
    if np.any(sigma <= 0):
        raise InputError(f"tolerances: {labels[int(np.argmin(sigma))]} has tolerance 0; every input needs sigma > 0")
    problem = sobol_problem(labels, sigma, groups)
    xa, xb, membership, names = saltelli_blocks(problem, samples, seed)
    n_groups = len(names)
    z_conf = norm.ppf(0.5 + conf_level / 2)
    resample = np.random.default_rng(seed + 1).integers(samples, size=(samples, num_resamples)) if num_resamples else None

    n_poses = len(poses)
    n_out = len(outputs)
    shape = (n_out, n_poses, n_groups)
    s1, s1c, st, stc = (np.zeros(shape) for _ in range(4))
    variance = np.zeros((n_out, n_poses))
    counts = _resample_counts(resample, samples) if resample is not None else None
    # Pose chunks sized so the cross-sampled twists (N, G, chunk, 6) stay near 60 MB.
    chunk = max(1, min(n_poses, int(60e6 / (8 * samples * (n_groups + 2) * max(6, n_out)))))
    starts = range(0, n_poses, chunk)
    if progress:
        from tqdm import tqdm

        starts = tqdm(starts, desc="Sobol indices", unit="chunk")
    delta = xb - xa
    for start in starts:
        sl = slice(start, start + chunk)
        c = coefficients[sl]                                          # (P, 6, D)
        ta = np.einsum("nd,prd->npr", xa, c)
        tb = np.einsum("nd,prd->npr", xb, c)
        # Outputs on A, B and every AB_k: the twist is linear, so T(AB_k) = T_A + (X_B - X_A)[:, k] E[:, k].
        if groups is None:
            tab = ta[:, None] + delta[:, :, None, None] * np.moveaxis(c, -1, 0)[None]      # (N, D, P, 6)
        else:
            tab = np.stack([ta + np.einsum("nd,prd->npr", delta[:, membership[:, k]], c[..., membership[:, k]])
                            for k in range(n_groups)], axis=1)                            # (N, G, P, 6)
        ya = np.stack([_output(ta, o) for o in outputs], axis=1)       # (N, O, P)
        yb = np.stack([_output(tb, o) for o in outputs], axis=1)
        yab = np.stack([_output(tab, o) for o in outputs], axis=2)     # (N, G, O, P)
        del tab
        # SALib.analyze.sobol normalises by the mean and std over all N (G + 2) outputs.
        total = samples * (n_groups + 2)
        mean = (ya.sum(0) + yb.sum(0) + yab.sum((0, 1))) / total
        meansq = ((ya ** 2).sum(0) + (yb ** 2).sum(0) + (yab ** 2).sum((0, 1))) / total
        std = np.sqrt(np.maximum(meansq - mean ** 2, 0.0))
        if np.any(std <= 0):
            raise InputError("output: constant at some pose (zero variance); no Sobol indices")
        ya, yb, yab = (ya - mean) / std, (yb - mean) / std, (yab - mean) / std
        variance[:, sl] = std ** 2
        for k in range(n_groups):
            # SALib's estimators, broadcast over (output, pose).
            s1[:, sl, k] = first_order(ya, yab[:, k], yb)
            st[:, sl, k] = total_order(ya, yab[:, k], yb)
        if counts is not None:
            b1, bt = _bootstrap(counts, ya, yb, yab)                  # (R, G, O, P)
            s1c[:, sl] = z_conf * np.moveaxis(b1.std(axis=0, ddof=1), 0, -1)
            stc[:, sl] = z_conf * np.moveaxis(bt.std(axis=0, ddof=1), 0, -1)

    dim = "group" if groups is not None else "error"
    lead = ("output", "pose", dim) if len(outputs) > 1 else ("pose", dim)
    squeeze = (lambda a: a) if len(outputs) > 1 else (lambda a: a[0])
    attrs_index = {"units": "1"}
    data = {
        "S1": (lead, squeeze(s1), {**attrs_index, "long_name": "first-order Sobol index"}),
        "ST": (lead, squeeze(st), {**attrs_index, "long_name": "total Sobol index"}),
        "S1_mean": (lead[:-2] + (dim,), squeeze(s1.mean(1)), {**attrs_index, "long_name": "S1, mean over poses"}),
        "ST_mean": (lead[:-2] + (dim,), squeeze(st.mean(1)), {**attrs_index, "long_name": "ST, mean over poses"}),
        "variance": (lead[:-1], squeeze(variance), {"long_name": "variance of the output",
                                                      "units": " or ".join(sorted({_UNITS[o] + "^2" for o in outputs}))}),
    }
    if resample is not None:
        data["S1_conf"] = (lead, squeeze(s1c), {**attrs_index, "long_name": f"{conf_level:.0%} bootstrap half-width of S1"})
        data["ST_conf"] = (lead, squeeze(stc), {**attrs_index, "long_name": f"{conf_level:.0%} bootstrap half-width of ST"})
    components = [o for o in outputs if o not in ("linear", "angular")]
    if components:
        # Closed form for a linear output: E_jk^2 sigma_k^2 / sum_k E_jk^2 sigma_k^2, summed over a group.
        rows = [OUTPUTS.index(o) for o in components]
        part = (coefficients[:, rows, :] * sigma) ** 2                 # (P, J, D)
        closed = np.einsum("pjd,dg->jpg", part, membership.astype(float)) / part.sum(-1).T[..., None]
        cf = np.full(shape, np.nan)
        for j, o in enumerate(components):
            cf[outputs.index(o)] = closed[j]
        if len(components) == len(outputs):
            data["S1_closed_form"] = (lead, squeeze(cf), {**attrs_index,
                                      "long_name": "closed form E_jk^2 sigma_k^2 / sum E_jk^2 sigma_k^2 (= S1 = ST)"})
        else:
            # Only the component outputs have one; keep it on their own coordinate, never NaN.
            data["S1_closed_form"] = (("component", "pose", dim), closed,
                                      {**attrs_index, "long_name": "closed form for the twist components"})
    coords = {"pose": np.arange(n_poses), dim: names,
              "z": ("pose", poses[:, 0], {"units": "mm"}), "psi": ("pose", poses[:, 1], {"units": "rad"}),
              "theta": ("pose", poses[:, 2], {"units": "rad"})}
    if len(outputs) > 1:
        coords["output"] = list(outputs)
    if "component" in {d for v in data.values() for d in v[0]}:
        coords["component"] = components
    if groups is None:
        sq = coefficients ** 2
        data["mu_p"] = ((dim,), np.sqrt(sq[:, :3].sum(1)).mean(0),
                        {"units": "mm per unit error", "long_name": "volumetric linear sensitivity (Eq. 16)"})
        data["mu_o"] = ((dim,), np.sqrt(sq[:, 3:].sum(1)).mean(0),
                        {"units": "rad per unit error", "long_name": "volumetric angular sensitivity (Eq. 16)"})
        coords["unit"] = (dim, ["rad" if lbl[:2] in ("da", "db", "dg") else "mm" for lbl in labels])
        coords["sigma"] = (dim, sigma, {"units": "mm or rad", "long_name": "standard deviation (tolerance / 6)"})
    ds = xr.Dataset(data, coords=coords, attrs={
        "title": "Sobol sensitivity indices of the terminal error",
        "output": ",".join(outputs), "output_units": ",".join(_UNITS[o] for o in outputs),
        "samples": samples, "evaluations": samples * (n_groups + 2), "seed": seed,
        "num_resamples": num_resamples, "conf_level": conf_level, "model": head.default_model if model is None else int(model),
        "error_set": error_set, "couple_scale_mm": couple_scale,
        "groups": groups if isinstance(groups, str) else ("custom" if groups else "none"),
        "method": "SALib sobol (Saltelli 2010 estimators), scrambled Sobol' sequence",
        "head": head.name, "preset_hash": head.preset_hash(),
    })
    return ds


def _resample_counts(resample, samples):
    """(R, N) counts: how often row i appears in bootstrap resample b (columns of ``resample``)."""
    n_resamples = resample.shape[1]
    flat = (resample + samples * np.arange(n_resamples)[None, :]).T.ravel()
    return np.bincount(flat, minlength=samples * n_resamples).reshape(n_resamples, samples).astype(float)


def _bootstrap(counts, ya, yb, yab):
    """SALib's bootstrap of first_order / total_order, as weighted means.

    ``first_order(A[r], AB[r], B[r])`` averages over the rows of each resample r_b; with the counts
    W[b, i] of row i in r_b every such mean is ``W @ f / N`` -- the same numbers (to rounding) in one
    matrix product instead of a gather of (N, R, ...) per input.  Returns (R, G, O, P) twice.
    """
    n = counts.shape[1]
    flat = lambda a: a.reshape(n, -1)
    # Variance of the resampled r_[A, B] (2N rows, ddof 0), shape (R, O*P).
    m1 = counts @ flat(ya + yb) / (2 * n)
    m2 = counts @ flat(ya ** 2 + yb ** 2) / (2 * n)
    var = (m2 - m1 ** 2)[:, None, :]
    first = counts @ flat(yb[:, None] * (yab - ya[:, None])).reshape(n, -1) / n
    total = counts @ (0.5 * (ya[:, None] - yab) ** 2).reshape(n, -1) / n
    r, g = counts.shape[0], yab.shape[1]
    first = first.reshape(r, g, -1) / var
    total = total.reshape(r, g, -1) / var
    shape = (r, g) + ya.shape[1:]
    return first.reshape(shape), total.reshape(shape)


def _outputs(output):
    if isinstance(output, str):
        output = list(OUTPUTS) if output == "all" else [output]
    output = list(output)
    for o in output:
        if o not in OUTPUTS:
            raise InputError(f"output: must be one of {', '.join(OUTPUTS)} or 'all', got {o!r}")
    if not output or len(set(output)) != len(output):
        raise InputError(f"output: must name distinct outputs, got {output!r}")
    return output


# --------------------------------------------------------------------------------------------
# the optional report section of ``pkmerror analyze`` (issue 7 item 4): ``--sobol``

#: parameters of the "sobol" section: N of Saltelli's scheme and the number of workspace poses
SOBOL_SECTION_DEFAULTS = {"samples": 1024, "poses": 20}
#: the groupings of the section: result dimension -> ``groups`` argument of :func:`sobol_indices`
_SECTION_GROUPINGS = {"sobol_limb": "limb", "sobol_kind": "kind"}


def _section_params(params: dict) -> dict:
    """Validated parameters of the "sobol" section: ``samples`` (a power of two >= 64), ``poses`` (>= 1)."""
    unknown = sorted(set(params) - set(SOBOL_SECTION_DEFAULTS))
    if unknown:
        raise InputError(f"section sobol: unknown parameter {unknown[0]} (allowed: {', '.join(SOBOL_SECTION_DEFAULTS)})")
    out = {}
    for key, default in SOBOL_SECTION_DEFAULTS.items():
        value = params.get(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise InputError(f"section sobol: {key} must be an integer >= 1, got {value!r}")
        out[key] = int(value)
    n = out["samples"]
    if n < 64 or n & (n - 1):
        raise InputError(f"section sobol: samples must be a power of two >= 64 (Sobol' sequence balance), got {n}")
    return out


def _section_compute(ctx):
    """Sobol' indices of every output (components, linear and angular norms) per error, per limb and per
    kind, at ``poses`` poses spread over the study's poses; the volumetric indices (Eq. 16) of the
    propagation model over all study poses, offsets included, beside them."""
    import xarray as xr

    from .study import _spread_subset

    params = ctx.settings["section_params"]["sobol"]
    index = _spread_subset(len(ctx.poses), params["poses"])
    poses = ctx.poses[index]
    options = dict(output="all", samples=params["samples"], seed=ctx.seed, model=ctx.propagation_model,
                   error_set=ctx.settings["error_set"], couple_scale=ctx.settings["couple_scale"])
    per_error = sobol_indices(ctx.head, poses, progress=ctx.progress, **options)
    labels = [str(x) for x in per_error["error"].values]
    dims = ("sobol_output", "sobol_pose", "sobol_input")
    data = {}
    for key in ("S1", "ST", "S1_conf", "ST_conf"):
        var = per_error[key].transpose("output", "pose", "error")
        data[f"sobol_{key}"] = (dims, var.values, dict(var.attrs))
    for key in ("S1_mean", "ST_mean"):
        var = per_error[key].transpose("output", "error")
        data[f"sobol_{key}"] = (("sobol_output", "sobol_input"), var.values, dict(var.attrs))
    data["sobol_variance"] = (("sobol_output", "sobol_pose"), per_error["variance"].transpose("output", "pose").values,
                              {"long_name": "variance of the output", "units": "mm^2 (dx dy dz linear), rad^2 (da db dg angular)"})
    coords = {
        "sobol_output": ("sobol_output", list(OUTPUTS), {"long_name": "terminal output: twist component of o' or error norm"}),
        "sobol_output_unit": ("sobol_output", [_UNITS[o] for o in OUTPUTS]),
        "sobol_pose": ("sobol_pose", np.arange(index.size)),
        "sobol_pose_index": ("sobol_pose", index, {"long_name": "index into pose of the Sobol poses"}),
        "sobol_input": ("sobol_input", labels, {"long_name": "source error or actuator offset (Sobol input)"}),
        "sobol_input_unit": ("sobol_input", per_error["unit"].values.astype(str)),
        "sobol_sigma": ("sobol_input", per_error["sigma"].values, {"units": "mm or rad (sobol_input_unit)",
                                                                   "long_name": "standard deviation (tolerance / 6)"}),
    }
    for dim, groups in _SECTION_GROUPINGS.items():
        grouped = sobol_indices(ctx.head, poses, groups=groups, **options)
        coords[dim] = (dim, [str(g) for g in grouped["group"].values], {"long_name": f"Sobol group (by {groups})"})
        for key in ("S1", "ST", "S1_conf", "ST_conf"):
            var = grouped[key].transpose("output", "pose", "group")
            data[f"{dim}_{key}"] = (("sobol_output", "sobol_pose", dim), var.values, dict(var.attrs))
        for key in ("S1_mean", "ST_mean"):
            var = grouped[key].transpose("output", "group")
            data[f"{dim}_{key}"] = (("sobol_output", dim), var.values, dict(var.attrs))
    # Volumetric indices (Eq. 16) of the propagation model over every valid study pose, offsets included.
    coefficients = ctx.coefficients[ctx.propagation_model]
    E = np.concatenate([coefficients.E, coefficients.Eq], axis=-1)
    if list(ctx.labels) + [lbl for lbl in labels if lbl.startswith("dq_")] != labels:
        raise RuntimeError("sobol section: Sobol inputs and study labels differ")
    valid = np.asarray(coefficients.valid) & np.all(np.isfinite(E), axis=(-2, -1))
    squared = E[valid] ** 2
    data["sobol_mu_p"] = ("sobol_input", np.sqrt(squared[:, :3].sum(1)).mean(0),
                          {"units": "mm per unit error", "long_name": "volumetric linear sensitivity (Eq. 16), all study poses"})
    data["sobol_mu_o"] = ("sobol_input", np.sqrt(squared[:, 3:].sum(1)).mean(0),
                          {"units": "rad per unit error", "long_name": "volumetric angular sensitivity (Eq. 16), all study poses"})
    attrs = {"sobol_samples": params["samples"], "sobol_evaluations_per_pose": int(per_error.attrs["evaluations"]),
             "sobol_seed": int(ctx.seed), "sobol_model": int(ctx.propagation_model),
             "sobol_method": per_error.attrs["method"], "sobol_conf_level": float(per_error.attrs["conf_level"]),
             "sobol_num_resamples": int(per_error.attrs["num_resamples"])}
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _section_render(ds) -> str:
    """The section's summary from the result Dataset: settings, the leading errors and groups of each norm."""
    from .report import html

    a = ds.attrs
    parts = [html.paragraph(
        f"Sobol' first-order (S1) and total (ST) indices of the terminal outputs of model {a['sobol_model']}, the "
        f"source errors and actuator offsets drawn from N(0, (t/6)^2) with the head's tolerances; SALib's "
        f"Saltelli-2010 estimators on a scrambled Sobol' sequence, N = {a['sobol_samples']} "
        f"({a['sobol_evaluations_per_pose']} evaluations per pose), seed {a['sobol_seed']}, at "
        f"{ds.sizes['sobol_pose']} poses spread over the {ds.sizes['pose']} study poses; the means over those poses are "
        "shown. Unlike the volumetric indices (Eq. 16, per unit error), they weigh each error by its tolerance. "
        "For a twist component the indices equal E_jk^2 sigma_k^2 / sum E^2 sigma^2; for the norms ST - S1 measures "
        "the interactions, and it is large: a norm is even in every error (zero-mean errors), so E[|dp| | e_k] "
        "hardly moves with e_k and S1 stays small; rank the errors by ST.")]
    items = []
    for output in ("linear", "angular"):
        st = ds["sobol_ST_mean"].sel(sobol_output=output)
        s1 = ds["sobol_S1_mean"].sel(sobol_output=output)
        top = np.argsort(-st.values)[:5]
        leading = ", ".join(f"{ds['sobol_input'].values[i]} (ST {st.values[i]:.3f})" for i in top)
        limbs = ", ".join(f"{g} {v:.3f}" for g, v in zip(ds["sobol_limb"].values,
                                                          ds["sobol_limb_S1_mean"].sel(sobol_output=output).values))
        kinds = ", ".join(f"{g} {v:.3f}" for g, v in zip(ds["sobol_kind"].values,
                                                          ds["sobol_kind_S1_mean"].sel(sobol_output=output).values))
        items.append((f"{output} error norm", f"sum of S1 {float(s1.sum()):.3f}; leading errors: {leading}; S1 by limb: "
                                              f"{limbs}; by kind: {kinds}"))
    parts.append(html.definition_list(items))
    return "".join(parts)


def _section_figures(ds) -> dict:
    from .plots.beyond import sobol_error_figure, sobol_group_figure, volumetric_share

    norms = ["linear", "angular"]
    sel = {"sobol_output": norms}
    sigma = ds["sobol_sigma"].values
    reference = np.stack([volumetric_share(ds["sobol_mu_p"].values, sigma),
                          volumetric_share(ds["sobol_mu_o"].values, sigma)])
    fig = sobol_error_figure(ds["sobol_input"].values, norms, ds["sobol_S1_mean"].sel(sel).values,
                             ds["sobol_ST_mean"].sel(sel).values, reference=reference,
                             reference_label="volumetric share (mu sigma)^2 / sum (mu sigma)^2")
    caption = (f"Sobol' indices of the linear (mm) and angular (rad) error norms per source error, means over "
               f"{ds.sizes['sobol_pose']} workspace poses (N = {ds.attrs['sobol_samples']}); dots: the volumetric "
               "index (Eq. 16: mu_p for the linear norm, mu_o for the angular) weighted by the error's sigma, as a share")
    groups = sobol_group_figure({
        "by limb": (ds["sobol_limb"].values, ds["sobol_limb_S1_mean"].sel(sel).values, ds["sobol_limb_ST_mean"].sel(sel).values),
        "by kind": (ds["sobol_kind"].values, ds["sobol_kind_S1_mean"].sel(sel).values, ds["sobol_kind_ST_mean"].sel(sel).values),
    }, norms)
    return {"sobol_errors": (fig, caption),
            "sobol_groups": (groups, "Sobol' indices of the linear and angular error norms per group (SALib groups: by "
                                     "limb, the limb's source errors and its dq_i; by kind), means over the Sobol poses")}


def _section_tables(ds) -> dict:
    import pandas as pd

    unit = ds["sobol_input_unit"].values.astype(str)
    columns = {"unit": unit, "sigma": ds["sobol_sigma"].values}
    for output in ("linear", "angular"):
        for key in ("S1", "ST"):
            columns[f"{key} {output}"] = ds[f"sobol_{key}_mean"].sel(sobol_output=output).values
    columns["mu_p (Eq. 16)"] = ds["sobol_mu_p"].values
    columns["mu_p unit"] = np.where(unit == "rad", "mm/rad", "mm/mm")
    columns["mu_o (Eq. 16)"] = ds["sobol_mu_o"].values
    columns["mu_o unit"] = np.where(unit == "rad", "rad/rad", "rad/mm")
    errors = pd.DataFrame(columns, index=pd.Index(ds["sobol_input"].values.astype(str), name="label"))
    rows = []
    for dim, grouping in (("sobol_limb", "limb"), ("sobol_kind", "kind")):
        for i, group in enumerate(ds[dim].values):
            row = {"grouping": grouping, "group": str(group)}
            for output in ("linear", "angular"):
                for key in ("S1", "ST"):
                    row[f"{key} {output}"] = float(ds[f"{dim}_{key}_mean"].sel(sobol_output=output).values[i])
            rows.append(row)
    groups = pd.DataFrame(rows).set_index("group")
    return {"sobol_errors": (errors, "Sobol' indices of the error norms (means over the Sobol poses) beside the "
                                     "volumetric indices mu_p, mu_o (Eq. 16, all study poses)"),
            "sobol_groups": (groups, "Sobol' indices of the error norms per group (means over the Sobol poses)")}


def report_section():
    """The "sobol" section of ``pkmerror analyze`` (:class:`pkmerror.study.Section`).

    Parameters (``Study.run(sections=[("sobol", {...})])``): ``samples`` (N, a power of two, default 1024)
    and ``poses`` (default 20, spread over the study's poses).  Result variables are prefixed ``sobol_``
    (dims ``sobol_output``, ``sobol_pose``, ``sobol_input``, ``sobol_limb``, ``sobol_kind``).
    """
    from .study import Section

    return Section("sobol", "Global sensitivity (Sobol' indices)", _section_compute, render=_section_render,
                   figures=_section_figures, tables=_section_tables, check=_section_params)
