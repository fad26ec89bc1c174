"""The study report: tables (:mod:`.tables`), figures (:mod:`.figures`) and the HTML page (:mod:`.html`).

Everything here reads a result Dataset only (``pkmerror.open_result``), never the head or the
numerical modules' internals, so a saved study can be re-reported.
"""

from __future__ import annotations

import json

from . import html
from .figures import build_figures
from .tables import build_tables

__all__ = ["build_figures", "build_tables", "render_report", "caveat_text"]


def caveat_text(ds) -> str:
    """The model-4 weighting caveat, with this run's couple weight and numbers."""
    couple = float(ds.attrs.get("couple_scale", 1.0))
    text = ("Model 4 stacks all five constraint wrenches and solves J t = G eps + Q dq with the generalized inverse "
            "J+ = (J^T J)^-1 J^T. Its force rows are lengths (mm) and its couple rows are dimensionless, so the "
            "result depends on the couple weight L that multiplies the couple rows: the generalized inverse is "
            f"not unit invariant. This run uses L = {couple:g} mm (--couple-scale).")
    models = [int(m) for m in ds["model"].values]
    labels = list(ds["error"].values.astype(str))
    if "da_1_2" in labels and 4 in models:
        values = {m: float(ds["mu_p"].sel(model=m, error="da_1_2")) for m in models}
        listed = ", ".join(f"model {m}: {v:.4g}" for m, v in values.items())
        text += (f" Errors seen only through the couples get a sensitivity that scales with L: volumetric "
                 f"mu_p(da_1_2) = {listed} mm/rad. With L = 1 mm model 4 is numerically close to model 3; "
                 "the spec's reference values are about 0.0031 mm/rad at L = 1 mm and 34.7 at L = 150 mm.")
    return text


def _tables_html(tables, names):
    return "".join(html.table(*tables[n], table_id=f"table-{n}") for n in names if n in tables)


def _figures_html(pngs, captions, names):
    return "".join(html.figure(pngs[n], captions[n], n) for n in names if n in pngs)


def render_report(ds, pngs: dict, captions: dict, tables: dict, timings: dict | None = None,
                  sections_html=()) -> str:
    """The self-contained report page.

    Parameters
    ----------
    ds : xarray.Dataset          the study result
    pngs, captions : dict        figure name -> PNG bytes, caption
    tables : dict                table name -> (DataFrame, caption) (:func:`build_tables`)
    timings : dict, optional     seconds per stage (run.json's)
    sections_html : sequence of (anchor, title, body-html) of optional sections
    """
    settings = json.loads(ds.attrs["settings_json"])
    head = ds.attrs.get("head", "")
    description = ds.attrs.get("head_description", "")
    mc_poses = settings.get("mc_poses_used", 0)
    p = html.paragraph
    sections = [
        # The drawing with the slot frames opens the report (issue 8): engineers look before they read.
        ("head", "The head", _figures_html(pngs, captions, ["drawing"]) + _tables_html(tables, ["parameters"])),
        ("summary", "Summary",
         p(f"Head {head}: {description}") +
         p(f"{ds.sizes['pose']} workspace poses; models {', '.join(str(int(m)) for m in ds['model'].values)}; "
           f"error set {settings['error_set']} ({ds.sizes['error']} source errors); coupled indices from model "
           f"{settings['propagation_model']} with couple weight L = {settings['couple_scale']:g} mm.") +
         _tables_html(tables, ["summary"])),
        ("workspace", "Reachable workspace",
         p(f"Volume {ds.attrs['workspace_volume']:.2f} mm·rad² over {ds.sizes.get('slice', 0)} z slices and "
           f"{ds.sizes.get('ray', 0)} rays (sliced partition, model.md §8); "
           f"{ds.attrs['workspace_n_poses']} grid poses.") +
         _figures_html(pngs, captions, ["workspace"])),
        ("sensitivity", "Sensitivity and identifiability (Figures 4-5, Table 4)",
         _figures_html(pngs, captions, ["fig4_position_sensitivity", "fig5_orientation_sensitivity"]) +
         _tables_html(tables, ["table4_sensitivity", "identifiability"]) +
         "<details><summary>Volumetric sensitivity of every source error</summary>" +
         _tables_html(tables, ["volumetric_sensitivity"]) + "</details>"),
        ("caveat", "Model 4: the weighting caveat", p(caveat_text(ds), "note")),
        ("propagation", "Error propagation (Figures 6-8, Tables 8-9)",
         p("Indices are the exact RMS of the error twists (closed form, every workspace pose): eta without "
           "interactions (the limb's own open chain, Eq. 17), etac with them (the platform error caused by "
           "the limb's errors through the closed loop, Eq. 18); rho = (eta - etac) / eta (Eqs. 19-20), "
           "positive when the other limbs compensate.") +
         _figures_html(pngs, captions, ["fig6_eta_l", "fig6_etac_l", "fig7_eta_a", "fig7_etac_a", "fig8_linear",
                                        "fig8_angular", "rho_l", "rho_a"]) +
         _tables_html(tables, ["table8_limb_deviation", "table9_terminal_deviation"])),
        ("montecarlo", "Monte Carlo check",
         p(f"The paper's procedure (mean norm over {settings['samples']} samples) on {mc_poses} poses spread "
           "over the workspace, against the exact RMS.") +
         _tables_html(tables, ["montecarlo_check"]) + _figures_html(pngs, captions, ["montecarlo_check"])),
        ("exact", "First-order model against the exact mechanism",
         _tables_html(tables, ["exact_check"]) + _figures_html(pngs, captions, ["exact_check"])),
    ]
    sections += list(sections_html)
    meta = [("pkmerror", ds.attrs.get("pkmerror_version", "")), ("preset", head),
            ("preset hash", ds.attrs.get("preset_hash", "")), ("seed", settings["seed"]),
            ("samples per Monte-Carlo pose", settings["samples"]), ("Monte-Carlo poses", mc_poses),
            ("method", settings["method"]), ("started", ds.attrs.get("started", "")),
            ("python / numpy", f"{ds.attrs.get('python', '')} / {ds.attrs.get('numpy', '')}"),
            ("units", ds.attrs.get("conventions", ""))]
    sections.append(("run", "Run metadata", html.definition_list(meta) +
                     _tables_html({"timings": _timings_frame(timings, ds)}, ["timings"]) +
                     "<details><summary>Preset (TOML)</summary><pre>" + html.escape(ds.attrs["preset_toml"]) +
                     "</pre></details>"))
    return html.document(f"pkmerror report: {head}", sections,
                         subtitle="Geometric error modelling and error propagation after Shen, Tang, Fang, "
                                  "Machines 2024, 12(9), 651. Units: mm and rad.")


def _timings_frame(timings, ds):
    from .tables import timings_table

    return timings_table(ds, timings)
