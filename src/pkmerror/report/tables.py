"""The report's tables, each a pandas DataFrame built from a result Dataset only.

Names follow the paper: Table 4 (sensitivities that differ between the models), Tables 8 and 9
(relative deviations, Eqs. 19-20) beside the paper's published numbers.  Every function takes the
Dataset of :meth:`pkmerror.study.Study.run` (or :func:`pkmerror.open_result`) and returns
``(DataFrame, caption)``; :func:`build_tables` collects them for the report and ``tables/*.csv``.
"""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pandas as pd

__all__ = ["build_tables", "parameters_table", "table4_sensitivity", "identifiability_table",
           "volumetric_table", "table8_limb_deviation", "table9_terminal_deviation", "montecarlo_table",
           "exact_table", "timings_table", "summary_table", "PAPER"]

#: the paper's published numbers (Shen et al. 2024): Tables 8-9 averages and the conclusions
PAPER = {"rho_l_mean": {1: 56.6, 2: 56.6, 3: 43.2}, "rho_l_terminal_mean": 47.7, "unidentified_models_1_3": 6,
         "unidentified_model_4": 0}

_ARCSEC = np.pi / (180.0 * 3600.0)


def _preset(ds) -> dict:
    return tomllib.loads(ds.attrs["preset_toml"])


def parameters_table(ds):
    """The head's parameters (from the stored preset) and tolerances (stored, internal units)."""
    preset = _preset(ds)
    units = preset.get("units", {})
    angle = units.get("angle", "deg")
    geometry = preset.get("geometry", {})
    rows = [("name", preset.get("name", ""), ""), ("description", preset.get("description", ""), "")]
    for key, value in geometry.items():
        unit = {"ra": "mm", "rb": "mm", "a": "mm", "stroke": "mm"}.get(key, "")
        rows.append((key, value, unit))
    rows.append(("z_home", round(float(ds.attrs["z_home"]), 4), "mm"))
    for key, value in preset.get("limits", {}).items():
        rows.append((f"limit {key}", value, angle))
    for i, limb in enumerate(preset.get("limbs", []), start=1):
        desc = ", ".join(f"{k} {v}" for k, v in limb.items() if k != "joints")
        rows.append((f"limb {i}", f"{limb.get('joints', '')}: {desc}", angle + " / unit vectors"))
    for key, value in preset.get("models", {}).items():
        rows.append((f"model {key}", " ".join(value) if isinstance(value, list) else value, "constraint wrenches"))
    tol = json.loads(ds.attrs["tolerances_json"])
    rows += [("tolerance position", tol["position_mm"], "mm"),
             ("tolerance orientation", tol["orientation_rad"] / _ARCSEC, "arcsec"),
             ("tolerance actuator offset", tol["actuator_offset_mm"], "mm"),
             ("tolerance passive joint", tol["passive_joint_rad"] / _ARCSEC, "arcsec"),
             ("tolerance distribution", "normal, sigma = T/6" + (", truncated at ±T/2" if tol["truncate"] else ""), "")]
    for label, value in sorted(tol.get("overrides", {}).items()):
        rows.append((f"tolerance {label}", value, "mm or rad"))
    frame = pd.DataFrame([(str(v) if not isinstance(v, (int, float)) else v, u) for _, v, u in rows],
                         index=pd.Index([k for k, _, _ in rows], name="parameter"), columns=["value", "unit"])
    frame["value"] = frame["value"].astype(object)
    return frame, "Head parameters (preset, file units) and tolerances"


def _models(ds):
    return [int(m) for m in ds["model"].values]


def volumetric_table(ds):
    """Every source error: volumetric mu_p and mu_o (Eq. 16) of every model."""
    data = {"display": ds["error_display"].values, "unit": ds["error_unit"].values}
    for m in _models(ds):
        data[f"mu_p model {m}"] = ds["mu_p"].sel(model=m).values
    for m in _models(ds):
        data[f"mu_o model {m}"] = ds["mu_o"].sel(model=m).values
    frame = pd.DataFrame(data, index=pd.Index(ds["error"].values.astype(str), name="error"))
    return frame, ("Volumetric sensitivity indices (Eq. 16) of every source error: mu_p in mm per unit error "
                   "(mm/mm, mm/rad), mu_o in rad per unit error (rad/mm, rad/rad)")


def table4_sensitivity(ds):
    """Table 4 equivalent: the errors whose sensitivity differs between the models (zero in some model
    or a different column), with mu_p, mu_o of each model and where it is zero."""
    zero = ds["zero_sensitivity"].values            # (model, error)
    differs = np.any(zero, axis=0) | ~ds["identical_all_models"].values.astype(bool)
    frame, _ = volumetric_table(ds)
    frame = frame[differs].copy()
    models = _models(ds)
    frame["zero in models"] = [" ".join(str(m) for m, z in zip(models, zero[:, j]) if z) or "-"
                               for j in np.flatnonzero(differs)]
    return frame, ("Table 4 equivalent: source errors whose sensitivities differ between the models "
                   "(volumetric mu_p, mu_o; 0 = not identified by that model)")


def identifiability_table(ds):
    """Per model: zero-sensitivity errors, numeric rank, and the paper's statement beside ours."""
    models = _models(ds)
    labels = ds["error"].values.astype(str)
    zero = ds["zero_sensitivity"].values
    union_over = json.loads(ds.attrs.get("identifiability_union_over", "[]"))
    union = ds.attrs.get("identifiability_union_zero", "").split()
    rows = []
    for i, m in enumerate(models):
        paper = ""
        if _paper_layout(ds) and len(models) == 4:
            paper = "identifies all" if m == 4 else "misses some (six over models 1-3)"
        rows.append((m, " ".join(ds["model_rows"].values[i].split()), int(zero[i].sum()),
                     " ".join(labels[zero[i]]) or "none", int(ds["rank"].values[i]), len(labels), paper))
    frame = pd.DataFrame(rows, columns=["model", "constraint rows", "zero sensitivity", "errors",
                                        "rank", "errors in set", "paper"]).set_index("model")
    caption = (f"Identifiability: errors with zero sensitivity over the whole workspace, per model. Union over "
               f"models {', '.join(map(str, union_over))}: {len(union)} errors ({' '.join(union) or 'none'}); "
               f"the paper: six over models 1-3, none in model 4")
    return frame, caption


def _paper_layout(ds) -> bool:
    """The paper's numbers apply (as a comparison) to a 2PRU-1PRS head only."""
    return [limb.get("joints") for limb in _preset(ds).get("limbs", [])] == ["PRU", "PRU", "PRS"]


def _indices(ds):
    """The exact indices in the layout of :func:`pkmerror.propagation_indices` (analytic)."""
    names = [f"{base}_{part}{suffix}" for base in ("eta", "etac", "platform") for part in ("l", "a")
             for suffix in ("", "_mean")]
    sub = ds[[n for n in names if n in ds]]
    sub = sub.reset_coords([c for c in sub.coords if c not in ("pose", "limb")], drop=True)
    sub.attrs = {"method": "analytic"}
    return sub


def table8_limb_deviation(ds):
    """Table 8 equivalent: workspace mean and max of rho_l,i and rho_a,i (Eq. 19), percent, with the paper's.

    The first columns take rho of the exact RMS indices (the spec's choice); the ``(mean norm)`` columns
    take it of the exact mean norms, the quantity the paper's Monte Carlo estimates.
    """
    from ..propagation import limb_deviation_table

    frame = limb_deviation_table(_indices(ds))
    if "eta_l_mean" in ds:
        by_mean = limb_deviation_table(_indices(ds), statistic="mean")
        frame.insert(4, "rho_l mean % (mean norm)", by_mean["rho_l mean %"])
        frame.insert(5, "rho_a mean % (mean norm)", by_mean["rho_a mean %"])
    if not _paper_layout(ds):
        frame["paper rho_l mean %"] = np.nan
    frame.attrs = {}
    return frame, ("Table 8 equivalent: relative deviations of the limb indices (Eq. 19), workspace mean and "
                   "maximum over every workspace pose, of the exact RMS indices and (mean norm) of the exact "
                   "mean norms; the paper's values are for its own head and tolerances: compare sign and order")


def table9_terminal_deviation(ds):
    """Table 9 equivalent: terminal relative deviations (Eq. 20) and of the full platform error."""
    from ..propagation import terminal_deviation_table

    frame = terminal_deviation_table(_indices(ds))
    if "eta_l_mean" in ds:
        frame.insert(2, "mean % (mean norm)", terminal_deviation_table(_indices(ds), statistic="mean")["mean %"])
    if not _paper_layout(ds):
        frame["paper mean %"] = np.nan
    frame.attrs = {}
    return frame, ("Table 9 equivalent: terminal relative deviations (Eq. 20, sums over the limbs) and of the "
                   "full platform error (1 - platform / sum of the limb indices), workspace mean and max, of the "
                   "exact RMS and (mean norm) of the exact mean norms")


_INDICES = ("eta_l", "eta_a", "etac_l", "etac_a", "platform_l", "platform_a")


def montecarlo_table(ds):
    """Monte Carlo vs the closed forms on the Monte-Carlo poses, per index: the paper's mean norm against the
    exact mean norm of the normal errors, the sample RMS against the exact RMS, and mean / RMS ratios."""
    if "mc_pose" not in ds.dims:
        return None
    index = ds["mc_pose_index"].values
    rows = []
    for name in _INDICES:
        exact_rms = ds[name].isel(pose=index).values
        mean, rms = ds[f"{name}_mc"].values, ds[f"{name}_mc_rms"].values
        ratio = mean / exact_rms
        row = [name, float(ratio.mean()), float(ratio.min()), float(ratio.max()),
               float(np.max(np.abs(rms - exact_rms) / exact_rms))]
        if f"{name}_mean" in ds:
            exact_mean = ds[f"{name}_mean"].isel(pose=index).values
            row.append(float(np.max(np.abs(mean - exact_mean) / exact_mean)))
            row.append(float(np.max(np.abs(mean - exact_mean) / ds[f"{name}_mc_sem"].values)))
        else:
            row += [np.nan, np.nan]
        rows.append(row)
    frame = pd.DataFrame(rows, columns=["index", "mean/RMS avg", "mean/RMS min", "mean/RMS max",
                                        "max |MC RMS - RMS|/RMS", "max |MC mean - mean|/mean",
                                        "max |MC mean - mean|/SEM"]).set_index("index")
    caption = (f"Monte Carlo ({ds.attrs.get('montecarlo_samples', 0)} samples per pose, seed "
               f"{ds.attrs.get('montecarlo_seed', '')}) on {index.size} poses spread over the workspace against the "
               "closed forms: the paper's index (mean norm) is a near-constant fraction of the RMS; the sample "
               "mean and RMS agree with the exact mean norm and RMS within the sampling error (SEM)")
    return frame, caption


def exact_table(ds):
    """First-order vs exact nonlinear platform error, max relative deviation per model and scale."""
    if "exact_deviation" not in ds:
        return None
    scales = ds["scale"].values
    frame = pd.DataFrame(ds["exact_deviation"].values, index=pd.Index(_models(ds), name="model"),
                         columns=[f"s = {s:g}" for s in scales])
    return frame, (f"First-order model vs the exact perturbed closed loop (model.md §10) at "
                   f"{ds.attrs.get('exact_poses', 0)} poses: max relative deviation, eps = s x unit errors; "
                   "it falls in proportion to s (second-order remainder)")


def timings_table(ds, timings=None):
    """Seconds per stage (run.json's, or the Dataset's compute stages)."""
    timings = json.loads(ds.attrs.get("timings_json", "{}")) if timings is None else timings
    frame = pd.DataFrame({"seconds": list(timings.values())}, index=pd.Index(list(timings), name="stage"))
    return frame, "Wall time per stage, seconds"


def summary_table(ds):
    """The headline numbers, ours beside the paper's."""
    rows = []
    models = _models(ds)
    zero = ds["zero_sensitivity"].values
    for i, m in enumerate(models):
        paper = ""
        if _paper_layout(ds) and len(models) == 4:
            paper = "0" if m == 4 else "> 0 (6 over models 1-3)"
        rows.append((f"zero-sensitivity errors, model {m}", int(zero[i].sum()), paper))
    union = ds.attrs.get("identifiability_union_zero", "").split()
    if _paper_layout(ds) and len(models) == 4:
        rows.append(("unidentified over models 1-3 (union)", len(union), 6))
    t8, _ = table8_limb_deviation(ds)
    for limb, row in t8.iterrows():
        rows.append((f"rho_l mean, limb {limb} (%)", round(row["rho_l mean %"], 2), row["paper rho_l mean %"]))
    for limb, row in t8.iterrows():
        rows.append((f"rho_a mean, limb {limb} (%)", round(row["rho_a mean %"], 2), np.nan))
    t9, _ = table9_terminal_deviation(ds)
    rows.append(("rho_l mean, terminal Eq. 20 (%)", round(t9.loc["rho_l (Eq. 20)", "mean %"], 2),
                 t9.loc["rho_l (Eq. 20)", "paper mean %"]))
    rows.append(("rho_a mean, terminal Eq. 20 (%)", round(t9.loc["rho_a (Eq. 20)", "mean %"], 2), np.nan))
    rows.append(("workspace volume (mm rad^2)", round(float(ds.attrs["workspace_volume"]), 2), np.nan))
    rows.append(("workspace poses", int(ds.sizes["pose"]), np.nan))
    mc = montecarlo_table(ds)
    if mc is not None:
        frame = mc[0]
        rows.append(("MC mean/RMS, etac_l (avg)", round(frame.loc["etac_l", "mean/RMS avg"], 4), np.nan))
        rows.append(("MC RMS vs exact RMS, max rel. diff.", float(f"{frame['max |MC RMS - RMS|/RMS'].max():.3g}"),
                     np.nan))
    frame = pd.DataFrame({"pkmerror": pd.Series([r[1] for r in rows], dtype=object),
                          "paper": pd.Series([r[2] for r in rows], dtype=object)})
    frame.index = pd.Index([r[0] for r in rows], name="quantity")
    return frame, "Summary: this head beside the paper's published findings (the paper's head and tolerances differ)"


def build_tables(ds, timings=None) -> dict:
    """Every table of the report: name -> (DataFrame, caption); names are the ``tables/*.csv`` stems."""
    tables = {
        "summary": summary_table(ds),
        "parameters": parameters_table(ds),
        "table4_sensitivity": table4_sensitivity(ds),
        "identifiability": identifiability_table(ds),
        "volumetric_sensitivity": volumetric_table(ds),
        "table8_limb_deviation": table8_limb_deviation(ds),
        "table9_terminal_deviation": table9_terminal_deviation(ds),
        "montecarlo_check": montecarlo_table(ds),
        "exact_check": exact_table(ds),
        "timings": timings_table(ds, timings),
    }
    return {name: value for name, value in tables.items() if value is not None}
