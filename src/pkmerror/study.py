"""The whole study of a head, in one pass, as one labelled xarray Dataset (issue 5).

Data flow (architecture.md): workspace -> inverse kinematics once -> ``ErrorModel.evaluate`` once per
model -> sensitivity and identifiability (from those E) -> propagation (from the propagation model's
E and E_q: exact RMS on every pose, Monte Carlo with ``samples`` per pose on ``mc_poses`` poses
spread over the workspace) -> optional sections -> tables, figures, report.

Nothing is recomputed downstream: every later stage takes the arrays of the stage before.  The
Dataset carries the preset TOML, its hash, the tolerances (JSON) and the run settings in its attrs,
so :func:`open_result` gives back everything needed to redraw every figure (:func:`figures`) and
every table (:mod:`pkmerror.report.tables`) without the head.

Dimensions: ``pose`` (workspace grid poses), ``mc_pose`` (the Monte-Carlo subset; ``mc_pose_index``
points into ``pose``), ``model``, ``error``, ``limb``, ``slice``, ``ray``; units in each variable's attrs.
"""

from __future__ import annotations

import contextlib
import datetime
import importlib
import importlib.util
import json
import math
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import xarray as xr

from .errors import error_table, offset_labels
from .errors_base import InputError
from .kinematics import inverse_kinematics
from .model import ErrorModel

__all__ = [
    "Study",
    "StudyContext",
    "Section",
    "open_result",
    "figures",
    "redraw",
    "write_outputs",
    "summary_text",
    "head_from_result",
    "optional_sections",
    "PAPER_VALUES",
    "STAGES",
]

#: stages timed in ``run.json`` and in the Dataset attrs, in order
STAGES = ("workspace", "kinematics", "error_models", "sensitivity", "propagation_analytic",
          "propagation_montecarlo", "exact_check", "sections", "report")

#: the paper's published numbers (Shen et al. 2024, Tables 8-9 and the conclusions), for comparison only:
#: its own head and tolerances, which the spec does not have (spec README).
PAPER_VALUES = {
    "rho_l_mean_limb12": 0.566,
    "rho_l_mean_limb3": 0.432,
    "rho_l_mean_terminal": 0.477,
    "unidentified_models_1_3": 6,
    "unidentified_model_4": 0,
}

#: modules that may contribute an optional report section (a ``report_section()`` -> :class:`Section`)
_SECTION_MODULES = ("synthesis", "globalsens", "calibration", "sweep", "exact", "toolpath")


# --------------------------------------------------------------------------------------------
# optional sections: the hook for beyond-the-paper analyses (allocation, Sobol, ...)

@dataclass(frozen=True)
class Section:
    """An optional report section contributed by another module.

    name : str                 what the user asks for (``--section NAME``), e.g. "allocate", "sobol"
    title : str                section heading in the report
    compute : (StudyContext) -> xarray.Dataset
        Runs once after the propagation stage; its variables and attrs are merged into the
        result (name them with a prefix, e.g. ``allocate_``, to stay clear of the core's names).
    render : (Dataset) -> str, optional
        HTML body of the section from the *result* Dataset only (escape every string:
        :func:`pkmerror.report.html.escape`).
    figures : (Dataset) -> dict[str, (Figure, caption)], optional
        Figures drawn from the result Dataset only; written to ``figures/NAME.png`` and embedded.
    tables : (Dataset) -> dict[str, (DataFrame, caption)], optional
        Tables written to ``tables/NAME.csv`` and shown in the section.
    check : (dict) -> dict, optional
        Validates the section's parameters before any stage runs (raise :class:`InputError`, one
        line) and returns them normalised (JSON-serialisable: they are stored in the settings).
        ``compute`` reads them from ``ctx.settings["section_params"][name]``.
    """

    name: str
    title: str
    compute: Callable
    render: Callable | None = None
    figures: Callable | None = None
    tables: Callable | None = None
    check: Callable | None = None


def optional_sections() -> dict:
    """The optional sections available in this installation: name -> :class:`Section`.

    A module in :data:`_SECTION_MODULES` takes part by defining ``report_section()`` returning a
    :class:`Section` (or a list of them); modules that are absent are skipped.
    """
    found = {}
    for module_name in _SECTION_MODULES:
        if importlib.util.find_spec(f"pkmerror.{module_name}") is None:
            continue
        module = importlib.import_module(f"pkmerror.{module_name}")
        provider = getattr(module, "report_section", None)
        if provider is None:
            continue
        provided = provider()
        for section in provided if isinstance(provided, (list, tuple)) else (provided,):
            found[section.name] = section
    return found


@dataclass
class StudyContext:
    """What a section's ``compute`` gets: the head and every array the core stages computed.

    head : Mechanism;  poses : (N, 3) z mm, psi rad, theta rad;  kinematics : Kinematics (N)
    coefficients : dict model -> ModelCoefficients (E (N, 6, n), Eq (N, 6, 3), condition, valid)
    propagation_model : int;  labels : tuple of n source-error labels;  settings : dict;  seed : int
    progress : bool;  executor : None or dict (workers / scheduler) when ``pkmerror.parallel`` exists
    """

    head: object
    poses: np.ndarray
    kinematics: object
    coefficients: dict
    propagation_model: int
    labels: tuple
    settings: dict
    seed: int
    progress: bool
    executor: object = None
    workspace: object = None


# --------------------------------------------------------------------------------------------
# the study

class _Timer:
    def __init__(self):
        self.seconds = {}

    @contextlib.contextmanager
    def stage(self, name):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start


class Study:
    """The paper's whole analysis of one head.

    Parameters
    ----------
    head : Mechanism
        With its tolerances (``head.with_tolerances`` to change them).
    error_set : {"paper68", "minimal61"}
    couple_scale : float
        L, mm: weight of the couple rows in model 4's generalized inverse (spec [A6]); models 1-3
        do not depend on it.
    models : sequence of int, optional
        Error models to evaluate (default: every model of the preset, 1-4 for 2PRU-1PRS).
    propagation_model : int, optional
        The model the coupled indices use (default: the preset's default model, 4).
    workspace : dict, optional
        Keyword arguments of :func:`pkmerror.workspace.reachable_workspace` (slices, rays, ...).

    Examples
    --------
    >>> study = Study(load_mechanism("2pru-1prs"))
    >>> ds = study.run(samples=100_000, seed=0, out="pkmerror-report")
    """

    def __init__(self, head, error_set: str = "paper68", couple_scale: float = 1.0, models=None,
                 propagation_model: int | None = None, workspace: dict | None = None):
        self.head = head
        self.error_set = error_set
        self.couple_scale = float(couple_scale)
        self.models = tuple(sorted(head.models)) if models is None else tuple(int(m) for m in models)
        for m in self.models:
            if m not in head.models:
                raise InputError(f"models: {m} is not a model of {head.name} (allowed: {sorted(head.models)})")
        if not self.models:
            raise InputError("models: give at least one model")
        self.propagation_model = head.default_model if propagation_model is None else int(propagation_model)
        if self.propagation_model not in self.models:
            raise InputError(f"propagation_model: {self.propagation_model} must be one of models {list(self.models)}")
        self.workspace_options = dict(workspace or {})
        self.timings = {}
        # Validates error_set and couple_scale up front, with the one-line errors of ErrorModel.
        self._error_models = {m: ErrorModel(head, m, error_set, self.couple_scale) for m in self.models}

    def __repr__(self):
        return (f"Study({self.head.name!r}, error_set={self.error_set!r}, couple_scale={self.couple_scale:g}, "
                f"models={list(self.models)})")

    def run(self, samples: int = 100_000, seed: int = 0, method: str = "both", progress: bool = True, out=None,
            mc_poses: int = 64, poses=None, sections=(), executor=None, exact_poses: int = 4) -> xr.Dataset:
        """Run every stage once and return the labelled result Dataset.

        Parameters
        ----------
        samples : int
            Monte-Carlo samples per pose (the paper's 10^5).
        seed : int
            Seed of the Monte-Carlo sampler; the run is deterministic for a seed.
        method : {"both", "analytic", "montecarlo"}
            "analytic": exact RMS indices on every pose; "montecarlo": mean norms on the Monte-Carlo
            poses only (the analytic indices are still computed: the figures need every pose); "both".
        progress : bool
            tqdm bars per stage.
        out : path, optional
            Write the report folder there (results.nc, report.html, figures/, tables/, run.json).
        mc_poses : int
            Poses of the Monte-Carlo check, spread evenly over the workspace (slice-major order); 0 skips it.
        poses : array-like (N, 3), optional
            Study these poses (z mm, psi rad, theta rad) instead of the workspace grid; the workspace
            boundary search still runs (volume, figure).
        sections : sequence of str or (str, dict)
            Optional sections by name (:func:`optional_sections`), or ``(name, params)`` to give a
            section its parameters, e.g. ``("allocate", {"linear_rms_mm": 0.01, "angular_rms_rad": 1e-4})``;
            the parameters are checked up front and stored in the settings (``section_params``).
        executor : optional
            Where the Monte Carlo runs: None (serial), or anything :func:`pkmerror.parallel.using_executor`
            takes (``{"workers": N}``, ``{"scheduler": ADDRESS}``, an Executor, a dask Client); the numbers are
            the same bit for bit.  Also passed to the optional sections.
        exact_poses : int
            Poses (spread over the workspace) of the first-order vs exact nonlinear check (model.md §10),
            every model, scales 1e-3 ... 1e-6; 0 skips it.

        Returns
        -------
        xarray.Dataset
        """
        if method not in ("both", "analytic", "montecarlo"):
            raise InputError(f"method: must be both, analytic or montecarlo, got {method!r}")
        for name, value, low in (("samples", samples, 1), ("mc_poses", mc_poses, 0), ("seed", seed, 0),
                                 ("exact_poses", exact_poses, 0)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise InputError(f"{name}: must be an integer >= {low}, got {value!r}")
        available = optional_sections() if sections else {}
        section_params = _section_requests(sections, available)
        sections = tuple(section_params)
        wall_start = time.perf_counter()
        timer = _Timer()
        started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        stages = _stage_bar(progress)

        stages.set_description("workspace")
        with timer.stage("workspace"):
            from .workspace import reachable_workspace

            ws = reachable_workspace(self.head, progress=progress, **self.workspace_options)
            study_poses = ws.poses if poses is None else _checked_poses(poses)
        stages.update()

        stages.set_description("kinematics")
        with timer.stage("kinematics"):
            kin = inverse_kinematics(self.head, study_poses[:, 0], study_poses[:, 1], study_poses[:, 2])
            if not np.all(kin.feasible):
                bad = int(np.count_nonzero(~kin.feasible))
                raise InputError(f"poses: {bad} of {kin.feasible.size} poses are infeasible "
                                 f"(first: {kin.reason[~kin.feasible][0]})")
        stages.update()

        stages.set_description("error models")
        with timer.stage("error_models"):
            # Eqs. 12-14: E and E_q once per model; every later stage reuses them.
            coefficients = {m: em.evaluate(kin) for m, em in self._error_models.items()}
        stages.update()

        labels = self._error_models[self.models[0]].labels
        settings = dict(samples=int(samples), seed=int(seed), method=method, mc_poses=int(mc_poses),
                        error_set=self.error_set, couple_scale=self.couple_scale, models=list(self.models),
                        propagation_model=self.propagation_model, custom_poses=poses is not None,
                        workspace=ws.settings, sections=list(sections), exact_poses=int(exact_poses),
                        section_params=section_params)

        stages.set_description("sensitivity")
        with timer.stage("sensitivity"):
            sensitivity = _sensitivity_stage(self.head, coefficients, labels, self.models, self._error_models)
        stages.update()

        stages.set_description("propagation (analytic)")
        with timer.stage("propagation_analytic"):
            analytic, maps = _analytic_stage(self.head, kin, coefficients[self.propagation_model],
                                             self._error_models[self.propagation_model])
        stages.update()

        mc_index = _spread_subset(len(study_poses), mc_poses if method != "analytic" else 0)
        settings["mc_poses_used"] = int(mc_index.size)
        settings["executor"] = ("serial" if executor is None else
                                executor.describe() if hasattr(executor, "describe") else json.dumps(executor, default=str))
        stages.set_description("propagation (Monte Carlo)")
        with timer.stage("propagation_montecarlo"):
            montecarlo = _montecarlo_stage(self.head, maps, mc_index, samples, seed, progress, executor)
        stages.update()

        stages.set_description("exact check")
        with timer.stage("exact_check"):
            exact = _exact_stage(self, study_poses, exact_poses, seed)
        stages.update()

        ds = _assemble(self, ws, study_poses, kin, coefficients, (sensitivity, analytic, montecarlo, exact), mc_index)

        stages.set_description("sections")
        with timer.stage("sections"):
            context = StudyContext(self.head, study_poses, kin, coefficients, self.propagation_model, labels,
                                   settings, int(seed), progress, executor, ws)
            for name in sections:
                extra = available[name].compute(context)
                ds = ds.merge(extra, combine_attrs="no_conflicts")
        stages.update()

        ds.attrs.update(_metadata(self.head, settings, started))
        # The Dataset holds the compute stages; run.json adds the report stage and the wall time
        # (results.nc cannot contain the time it takes to write itself).
        ds.attrs["timings_json"] = json.dumps({k: round(v, 4) for k, v in timer.seconds.items()})
        ds.attrs["compute_seconds"] = round(time.perf_counter() - wall_start, 4)
        stages.set_description("report")
        if out is not None:
            with timer.stage("report"):
                write_outputs(ds, out, progress=progress, timings=dict(timer.seconds))
            write_run_json(ds, out, timer.seconds, time.perf_counter() - wall_start)
        self.timings = dict(timer.seconds)    # of the last run, with the report stage (run.json's)
        stages.update()
        stages.close()
        return ds


def _section_requests(sections, available) -> dict:
    """``sections`` items (a name, or ``(name, params)``) -> {name: checked params}, in request order.

    A name given twice is one section; its params are those given (twice with different params is an error).
    """
    raw = {}
    for item in sections:
        if isinstance(item, str):
            name, params = item, {}
        elif isinstance(item, (tuple, list)) and len(item) == 2 and isinstance(item[0], str):
            name, params = item
        else:
            raise InputError(f"sections: each item must be a name or (name, params), got {item!r}")
        if name not in available:
            raise InputError(f"section {name}: not available (available: {', '.join(sorted(available)) or 'none'})")
        if not isinstance(params, dict):
            raise InputError(f"section {name}: params must be a dict, got {type(params).__name__}")
        if raw.get(name) and params and params != raw[name]:
            raise InputError(f"section {name}: requested twice with different params")
        raw[name] = dict(params) or raw.get(name, {})
    requests = {}
    for name, params in raw.items():
        check = available[name].check
        params = dict(check(params)) if check is not None else params
        try:
            json.dumps(params)
        except (TypeError, ValueError):
            raise InputError(f"section {name}: params must be JSON-serialisable (numbers, strings, lists)") from None
        requests[name] = params
    return requests


def _stage_bar(progress):
    from tqdm import tqdm

    return tqdm(total=len(STAGES), desc="study", unit="stage", disable=not progress, leave=False)


def _checked_poses(poses) -> np.ndarray:
    arr = np.asarray(poses, dtype=float)
    if arr.ndim == 1 and arr.size == 3:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise InputError(f"poses: must have shape (N, 3) of (z mm, psi rad, theta rad), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError("poses: must be finite")
    return arr


def _spread_subset(n: int, k: int) -> np.ndarray:
    """``k`` pose indices spread evenly over ``0 .. n-1`` (the workspace is slice-major, so this
    covers every slice and, within a slice, the whole (psi, theta) grid); all poses if k >= n."""
    if k <= 0 or n == 0:
        return np.zeros(0, dtype=int)
    if k >= n:
        return np.arange(n)
    return np.unique(np.round(np.linspace(0, n - 1, k)).astype(int))


# --------------------------------------------------------------------------------------------
# stages that delegate to the numerical modules (sensitivity, propagation, exact)

def _sensitivity_stage(head, coefficients, labels, models, error_models):
    """Volumetric sensitivities (Eqs. 15-16) and identifiability (Table 4) from the E already computed.

    Returns a Dataset over (model, error): mu_p, mu_o (volumetric), mu_p_max, mu_o_max, zero_sensitivity,
    and identical_all_models (error), rank (model); the per-pose mu are not kept (they are |E| columns,
    recomputable from the preset), which keeps results.nc small.
    """
    from .sensitivity import identifiability, local_sensitivity, volumetric_indices

    by_model = {m: coefficients[m].E for m in models}
    local = local_sensitivity(by_model, labels)
    volumetric = volumetric_indices(local)
    square = tuple(m for m in models if not error_models[m].overconstrained) or tuple(models)
    ident = identifiability(by_model, labels, length_scale=float(head.rb), union_over=square)
    zero = np.array([[label in ident.zero[m] for label in labels] for m in models])
    duplicates = {str(m): [[a, b, int(sign)] for a, b, sign in ident.duplicates[m]] for m in models}
    unit_p = local["mu_p_unit"].values.astype(str)
    unit_o = local["mu_o_unit"].values.astype(str)
    dims = ("model", "error")
    ds = xr.Dataset(
        {
            "mu_p": (dims, volumetric["mu_p"].values,
                     {"long_name": "volumetric position sensitivity (Eqs. 15-16): workspace mean of |E[dx,dy,dz; n]|",
                      "units": "mm/mm (position errors), mm/rad (orientation errors): see mu_p_unit"}),
            "mu_o": (dims, volumetric["mu_o"].values,
                     {"long_name": "volumetric orientation sensitivity (Eqs. 15-16): workspace mean of |E[da,db,dg; n]|",
                      "units": "rad/mm (position errors), rad/rad (orientation errors): see mu_o_unit"}),
            "mu_p_max": (dims, np.stack([ident.max_mu_p[m] for m in models]),
                         {"long_name": "maximum over the poses of |E[dx,dy,dz; n]|", "units": "see mu_p_unit"}),
            "mu_o_max": (dims, np.stack([ident.max_mu_o[m] for m in models]),
                         {"long_name": "maximum over the poses of |E[da,db,dg; n]|", "units": "see mu_o_unit"}),
            "zero_sensitivity": (dims, zero, {"long_name": f"zero sensitivity over the workspace (relative tol {ident.tol:g})"}),
            "identical_all_models": (("error",), np.isin(labels, ident.identical_all),
                                     {"long_name": "E column identical in every model"}),
            "rank": (("model",), np.array([ident.rank[m] for m in models]),
                     {"long_name": f"numeric rank of the stacked workspace E (rank tol {ident.rank_tol:g})"}),
            "n_zero": (("model",), zero.sum(axis=1), {"long_name": "number of zero-sensitivity errors"}),
        },
        coords={"model": ("model", np.array(models)), "error": ("error", list(labels)),
                "mu_p_unit": ("error", unit_p), "mu_o_unit": ("error", unit_o)},
    )
    ds.attrs = {
        "identifiability_union_over": json.dumps(list(square)),
        "identifiability_union_zero": " ".join(ident.union_zero),
        "identifiability_length_scale_mm": float(ident.length_scale),
        "identifiability_duplicates_json": json.dumps(duplicates),
    }
    return ds


def _analytic_stage(head, kin, coeffs, error_model):
    """Exact-RMS propagation indices (Eqs. 17-20) on every pose, from the propagation model's E and E_q.

    Returns (Dataset over (pose, limb) with eta_l, eta_a, etac_l, etac_a, rho_l, rho_a and the
    terminal / platform variables over pose; the sigma-scaled maps, reused by the Monte Carlo).
    """
    from .propagation import analytic_indices, indices_dataset, propagation_maps

    maps = propagation_maps(error_model, kin, coeffs.E, coeffs.Eq, head.tolerances)
    ds = indices_dataset(analytic_indices(maps, truncate=head.tolerances.truncate), kin.pose.reshape(-1, 3),
                         method="analytic")
    # The analytic index *is* the RMS and has no sampling error: its _rms / _sem twins carry nothing.
    # "_mean" stays: the exact mean norm of the normal errors, the quantity the paper's Monte Carlo estimates.
    ds = ds.drop_vars([v for v in ds.data_vars if v.endswith(("_rms", "_sem"))])
    ds = ds.drop_vars(["z", "psi", "theta"])
    ds.attrs = {"propagation_variables": ",".join(maps.variables)}
    return ds, maps


def _montecarlo_stage(head, maps, mc_index, samples, seed, progress, executor=None):
    """The paper's Monte Carlo (mean norm over ``samples`` common samples) on the poses ``mc_index``.

    Serial, or spread over ``executor`` (:mod:`pkmerror.parallel`: the same numbers bit for bit).
    Returns a Dataset over (mc_pose, limb): every index with suffix ``_mc`` (mean norm), ``_mc_rms``
    (sample RMS, to compare with the exact RMS) and ``_mc_sem`` (standard error of the mean).
    """
    from .propagation import SAMPLE_BLOCK, indices_dataset, monte_carlo_indices

    if mc_index.size == 0:
        return xr.Dataset(attrs={"montecarlo_samples": 0})
    subset = maps.take(mc_index)
    if executor is None:
        values = monte_carlo_indices(subset, samples, seed, head.tolerances.truncate, progress=progress)
    else:
        from .parallel import distributed_monte_carlo

        values = distributed_monte_carlo(subset, samples, seed, head.tolerances.truncate, executor=executor,
                                         progress=progress)
    ds = indices_dataset(values, np.zeros((mc_index.size, 3)), method="montecarlo")
    ds = ds.drop_vars(["z", "psi", "theta", "pose"]).rename({"pose": "mc_pose"})
    # "_mean" repeats the index itself for the Monte Carlo (the index *is* the sample mean).
    ds = ds.drop_vars([v for v in ds.data_vars if v.endswith("_mean")])
    renamed = {}
    for name in ds.data_vars:
        for suffix in ("_rms", "_sem"):
            if name.endswith(suffix):
                renamed[name] = name[: -len(suffix)] + "_mc" + suffix
                break
        else:
            renamed[name] = name + "_mc"
    ds = ds.rename(renamed)
    for name in ds.data_vars:
        ds[name].attrs["long_name"] = ds[name].attrs.get("long_name", "") + " (Monte Carlo poses)"
    ds.attrs = {"montecarlo_samples": int(samples), "montecarlo_seed": int(seed),
                "montecarlo_sample_block": int(SAMPLE_BLOCK),
                "montecarlo_rng": "common random numbers over poses, pkmerror.propagation scheme"}
    return ds


def _exact_stage(study, poses, n_poses, seed):
    """First-order E vs the exact perturbed closed loop (model.md §10) at ``n_poses`` spread poses.

    Returns a Dataset over (model, scale): the maximum over the poses of the relative deviation
    (position and orientation rows separately, the larger of the two).
    """
    from .exact import linearization_check

    index = _spread_subset(len(poses), n_poses)
    if index.size == 0:
        return xr.Dataset()
    runs = [linearization_check(study.head, poses[index], model=m, seed=seed, error_set=study.error_set,
                                couple_scale=study.couple_scale) for m in study.models]
    deviation = np.stack([r["deviation"].max("pose").values for r in runs])
    converged = np.stack([r["converged"].all("pose").values for r in runs])
    return xr.Dataset(
        {"exact_deviation": (("model", "scale"), deviation,
                             {"units": "1", "long_name": "max over the check poses of |t_exact - t_linear| / |t_linear| "
                              "(position and orientation rows separately; eps = s eps_hat, unit-size eps_hat)"}),
         "exact_converged": (("model", "scale"), converged, {"long_name": "every exact solve converged"})},
        coords={"model": ("model", np.array(study.models)), "scale": ("scale", runs[0]["scale"].values,
                                                                       {"units": "1", "long_name": "error scale s"}),
                "exact_pose_index": ("exact_pose", index, {"long_name": "index into pose of the exact-check poses"})},
        attrs={"exact_poses": int(index.size)},
    )


# --------------------------------------------------------------------------------------------
# the Dataset

def _error_coords(head, error_set):
    table = error_table(head, error_set)
    unit_attrs = {"long_name": "source error label (component_limb_slot), spec model.md §4.3"}
    return {
        "error": ("error", [e.label for e in table], unit_attrs),
        "error_number": ("error", np.array([e.number for e in table]), {"long_name": "number in the error set, 1-based"}),
        "error_display": ("error", [e.display for e in table], {"long_name": "display symbol"}),
        "error_unit": ("error", [e.unit for e in table], {"long_name": "unit of the source error"}),
        "error_kind": ("error", [e.kind for e in table], {"long_name": "position (mm) or orientation (rad)"}),
        "error_limb": ("error", np.array([e.limb for e in table]), {"long_name": "limb, 1-based"}),
        "error_slot": ("error", np.array([e.slot for e in table]), {"long_name": "slot frame of the limb chain"}),
        "error_slot_name": ("error", [e.slot_name for e in table], {"long_name": "slot frame name"}),
        "error_meaning": ("error", [e.meaning for e in table], {"long_name": "physical meaning"}),
    }


def _assemble(study, ws, poses, kin, coefficients, parts, mc_index):
    head = study.head
    n_poses = len(poses)
    wsd = ws.to_dataset()
    coords = {
        "pose": ("pose", np.arange(n_poses)),
        "z": ("pose", poses[:, 0], {"units": "mm", "long_name": "pose z of o'"}),
        "psi": ("pose", poses[:, 1], {"units": "rad", "long_name": "pose psi (rotation about the U1 axes)"}),
        "theta": ("pose", poses[:, 2], {"units": "rad", "long_name": "pose theta (rotation about u)"}),
        "model": ("model", np.array(study.models), {"long_name": "error model (spec model.md §7)"}),
        "model_rows": ("model", [" ".join(head.models[m]) for m in study.models],
                       {"long_name": "constraint wrenches of the model, beside the actuation rows A1..A3"}),
        "limb": ("limb", np.arange(1, head.n_limbs + 1), {"long_name": "limb, 1-based"}),
        "offset": ("offset", list(offset_labels(head)), {"units": "mm", "long_name": "actuator zero offsets"}),
        "slice": ("slice", wsd["slice"].values),
        "z_slice": ("slice", wsd["z_slice"].values, dict(wsd["z_slice"].attrs)),
        "ray": ("ray", wsd["ray"].values),
        "ray_angle": ("ray", wsd["ray_angle"].values, dict(wsd["ray_angle"].attrs)),
    }
    if mc_index.size:
        coords["mc_pose"] = ("mc_pose", np.arange(mc_index.size))
        coords["mc_pose_index"] = ("mc_pose", mc_index, {"long_name": "index into pose of the Monte-Carlo poses"})
    coords.update(_error_coords(head, study.error_set))
    pose_slice = (wsd["pose_slice"].values if poses is ws.poses else np.full(n_poses, -1))
    data = {
        "pose_slice": ("pose", pose_slice, {"long_name": "workspace slice of the pose (-1: user poses)"}),
        "q": (("pose", "limb"), kin.q, {"units": "mm", "long_name": "actuator displacement along the rail"}),
        "condition": (("model", "pose"), np.stack([coefficients[m].condition for m in study.models]),
                      {"units": "1", "long_name": "Frobenius condition number of the weighted J"}),
        "valid": (("model", "pose"), np.stack([coefficients[m].valid for m in study.models]),
                  {"long_name": "pose reachable and J regular"}),
    }
    for name in ("boundary", "capped", "star_violation", "slice_area", "centre_feasible"):
        var = wsd[name]
        data[name] = (var.dims, var.values, dict(var.attrs))
    ds = xr.Dataset(data, coords=coords)
    attrs = {}
    for part in parts:
        attrs.update(part.attrs)
    # "override": coordinate attrs (units, long names) come from the core Dataset, the first one
    ds = xr.merge([ds, *parts], combine_attrs="override", join="exact", compat="no_conflicts")
    ds.attrs = attrs
    ds.attrs.update({
        "workspace_volume": float(ws.volume),
        "workspace_volume_units": "mm rad^2",
        "workspace_settings": json.dumps(ws.settings, sort_keys=True),
        "workspace_star_shaped": int(ws.star_shaped),
        "workspace_n_poses": int(ws.n_poses),
        "z_home": float(study.head.z_home),
    })
    return ds


def _metadata(head, settings, started):
    from . import __version__

    return {
        "title": f"pkmerror study of {head.name}",
        "pkmerror_version": __version__,
        "head": head.name,
        "head_description": head.description,
        "preset_hash": head.preset_hash(),
        "preset_toml": head.preset_toml(),
        "tolerances_json": json.dumps(head.tolerances.to_dict(), sort_keys=True),
        "settings_json": json.dumps(settings, sort_keys=True),
        "error_set": settings["error_set"],
        "couple_scale": float(settings["couple_scale"]),
        "couple_scale_units": "mm",
        "propagation_model": int(settings["propagation_model"]),
        "samples": int(settings["samples"]),
        "seed": int(settings["seed"]),
        "method": settings["method"],
        "started": started,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "conventions": "lengths mm, angles rad; twist rows dx dy dz da db dg of o' in world axes",
    }


def settings_of(ds) -> dict:
    """The run settings stored in a result Dataset."""
    return json.loads(ds.attrs["settings_json"])


def timings_of(ds) -> dict:
    """Seconds per stage stored in a result Dataset."""
    return json.loads(ds.attrs.get("timings_json", "{}"))


def head_from_result(ds):
    """The head of a result: the stored preset TOML with the stored tolerances (a :class:`Mechanism`)."""
    import tempfile
    from types import MappingProxyType

    from .mechanism import load_mechanism
    from .tolerances import Tolerances

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "preset.toml"
        path.write_text(ds.attrs["preset_toml"])
        head = load_mechanism(path)
    tol = json.loads(ds.attrs["tolerances_json"])
    tol["overrides"] = MappingProxyType(dict(tol.get("overrides", {})))
    return head.with_tolerances(Tolerances(**tol))


def open_result(path) -> xr.Dataset:
    """Read ``results.nc`` (or the report folder holding it) back, loaded into memory.

    The Dataset equals the one :meth:`Study.run` returned (values, coordinates and attrs).
    """
    path = Path(path)
    if path.is_dir():
        path = path / "results.nc"
    if not path.is_file():
        raise InputError(f"result {path}: does not exist (expected a results.nc written by pkmerror analyze)")
    with xr.open_dataset(path) as ds:
        loaded = ds.load()
    if "preset_toml" not in loaded.attrs:
        raise InputError(f"result {path}: not a pkmerror study (no preset_toml attribute)")
    return loaded


# --------------------------------------------------------------------------------------------
# figures, outputs, summary

def figures(ds, names=None) -> dict:
    """Every report figure drawn from a result Dataset alone: name -> (matplotlib Figure, caption).

    ``names`` selects some (see :data:`pkmerror.report.figures.FIGURES`); optional sections add theirs.
    """
    from .report.figures import FIGURES, build_figures

    core = [n for n in (FIGURES if names is None else names) if n in FIGURES]
    out = build_figures(ds, core)
    for section in _sections_of(ds):
        if section.figures is not None:
            for name, value in section.figures(ds).items():
                if names is None or name in names:
                    out[name] = value
    return out


def redraw(ds_or_path, name: str):
    """One figure of a saved study: ``redraw("pkmerror-report/results.nc", "fig6_linear_indices")`` -> Figure."""
    ds = ds_or_path if isinstance(ds_or_path, xr.Dataset) else open_result(ds_or_path)
    drawn = figures(ds, [name])
    if name not in drawn:
        from .report.figures import FIGURES

        raise InputError(f"figure {name}: unknown or not in this result (figures: {', '.join(FIGURES)})")
    return drawn[name][0]


def _sections_of(ds):
    wanted = settings_of(ds).get("sections", [])
    if not wanted:
        return []
    available = optional_sections()
    return [available[n] for n in wanted if n in available]


def write_outputs(ds, out, progress: bool = False, timings: dict | None = None) -> Path:
    """Write the report folder: results.nc, tables/*.csv, figures/*.png, report.html.

    ``run.json`` is written by :func:`write_run_json` (it needs the report's own time).
    """
    import matplotlib.pyplot as plt

    from .report import build_tables, html, render_report

    folder = Path(out)
    (folder / "figures").mkdir(parents=True, exist_ok=True)
    (folder / "tables").mkdir(parents=True, exist_ok=True)
    ds.to_netcdf(folder / "results.nc")
    tables = build_tables(ds, timings)
    extra_sections = []
    drawn = figures(ds)
    section_tables = {}
    for section in _sections_of(ds):
        if section.tables is not None:
            section_tables.update(section.tables(ds))
    for name, (frame, _caption) in {**tables, **section_tables}.items():
        frame.to_csv(folder / "tables" / f"{name}.csv")
    pngs, captions = {}, {}
    from tqdm import tqdm

    for name, (fig, caption) in tqdm(drawn.items(), desc="figures", unit="fig", disable=not progress, leave=False):
        pngs[name] = html.figure_png(fig)
        captions[name] = caption
        (folder / "figures" / f"{name}.png").write_bytes(pngs[name])
        plt.close(fig)   # figures made through pyplot (the drawing) would otherwise stay registered
    for section in _sections_of(ds):
        body = section.render(ds) if section.render is not None else ""
        names = list(section.figures(ds)) if section.figures is not None else []
        body += "".join(html.figure(pngs[n], captions[n], n) for n in names if n in pngs)
        if section.tables is not None:
            body += "".join(html.table(f, c, table_id=f"table-{n}") for n, (f, c) in section.tables(ds).items())
        extra_sections.append((f"section-{section.name}", section.title, body))
    page = render_report(ds, pngs, captions, tables, timings, extra_sections)
    (folder / "report.html").write_text(page, encoding="utf-8")
    return folder


def write_run_json(ds, out, timings: dict, wall_seconds: float) -> Path:
    """``run.json``: version, preset name and hash, seed, samples, poses, timings per stage, wall time."""
    settings = settings_of(ds)
    record = {
        "pkmerror_version": ds.attrs.get("pkmerror_version", ""),
        "preset": ds.attrs.get("head", ""),
        "preset_hash": ds.attrs.get("preset_hash", ""),
        "seed": settings["seed"],
        "samples": settings["samples"],
        "mc_poses": settings.get("mc_poses_used", 0),
        "poses": int(ds.sizes["pose"]),
        "error_set": settings["error_set"],
        "couple_scale_mm": settings["couple_scale"],
        "models": settings["models"],
        "propagation_model": settings["propagation_model"],
        "method": settings["method"],
        "sections": settings.get("sections", []),
        "started": ds.attrs.get("started", ""),
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
        "wall_time_s": round(wall_seconds, 3),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "machine": platform.machine(),
    }
    path = Path(out) / "run.json"
    path.write_text(json.dumps(record, indent=2) + "\n")
    return path


def summary_text(ds, timings: dict | None = None) -> str:
    """The summary table printed at the end of ``pkmerror analyze`` (ours beside the paper's)."""
    from .report.tables import summary_table

    frame, caption = summary_table(ds)
    width = max(len(str(i)) for i in frame.index)
    lines = [f"pkmerror analyze: {ds.attrs.get('head', '')} (preset {ds.attrs.get('preset_hash', '')}), "
             f"{ds.sizes['pose']} poses, seed {ds.attrs.get('seed', '')}",
             f"{'quantity':<{width}}  {'pkmerror':>12}  paper"]
    for quantity, row in frame.iterrows():
        ours, paper = row["pkmerror"], row["paper"]
        paper = "" if isinstance(paper, float) and math.isnan(paper) else paper
        ours_text = f"{ours:.4g}" if isinstance(ours, float) else str(ours)
        lines.append(f"{quantity:<{width}}  {ours_text:>12}  {paper}")
    timings = timings_of(ds) if timings is None else timings
    if timings:
        lines.append("time: " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()))
    return "\n".join(lines)
