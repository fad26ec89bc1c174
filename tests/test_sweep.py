"""Design sweeps against independent routes: the workspace search, propagation_indices, the loader.

(Serial vs Dask for a sweep: tests/test_parallel.py.)
"""

import numpy as np
import pytest
import xarray as xr

import pkmerror as pe
from pkmerror.cli import run
from pkmerror.errors_base import InputError, PresetError
from pkmerror.sweep import parse_range, plot_sweep
from pkmerror.workspace import reachable_workspace

WORKSPACE = {"slices": 4, "rays": 16, "grid_step_deg": 12.0}


@pytest.fixture(scope="module")
def grid():
    return pe.sweep("2pru-1prs", {"ra": [290.0, 310.0], "a": [120.0, 380.0, 420.0]}, tolerance_scale=[0.5, 1.0, 2.0],
                    workspace=WORKSPACE)


def test_parse_range():
    assert np.allclose(parse_range("280:320:5"), np.arange(280, 321, 5))
    assert np.allclose(parse_range("0.5:2:0.5"), [0.5, 1.0, 1.5, 2.0])
    assert np.allclose(parse_range("0.1:0.3:0.1"), [0.1, 0.2, 0.3])   # STOP kept despite rounding
    assert np.allclose(parse_range("1,3,2"), [1, 3, 2])
    assert np.allclose(parse_range("7"), [7])
    for bad in ("", "a:b:c", "1:2", "1:2:0", "2:1:1", "1:nan:1", "1,1", "inf", "1:1e9:1e-3"):
        with pytest.raises(InputError, match="--param ra"):
            parse_range(bad, "--param ra")


def test_sweep_dims_units_and_invalid_points(grid):
    assert dict(grid.sizes) == {"ra": 2, "a": 3, "tolerance_scale": 3, "limb": 3}
    assert grid["ra"].attrs["units"] == "mm" and grid["workspace_volume"].attrs["units"] == "mm rad^2"
    assert grid["platform_l_mean"].dims == ("ra", "a", "tolerance_scale")
    assert grid["rho_l_mean"].dims == ("ra", "a", "tolerance_scale", "limb")
    # a = 120 mm cannot reach: recorded with the loader's own one-line message, not raised
    for ra in (290.0, 310.0):
        with pytest.raises(PresetError) as caught:
            pe.load_mechanism("2pru-1prs", ra=ra, a=120.0)
        point = grid.sel(ra=ra, a=120.0)
        assert not bool(point["valid"]) and str(point["reason"].values) == str(caught.value)
        assert np.isnan(point["workspace_volume"]) and np.isnan(point["platform_l_mean"]).all()
    assert grid["valid"].sel(a=[380.0, 420.0]).all()
    assert int(grid.attrs["invalid_points"]) == 2


def test_sweep_matches_the_workspace_and_propagation_modules(grid):
    head = pe.load_mechanism("2pru-1prs", ra=310.0, a=380.0)
    ws = reachable_workspace(head, **WORKSPACE)
    point = grid.sel(ra=310.0, a=380.0, tolerance_scale=1.0)
    assert float(point["workspace_volume"]) == ws.volume
    assert int(point["workspace_poses"]) == ws.n_poses
    assert float(point["z_home"]) == head.z_home
    ix = pe.propagation_indices(head, ws.poses, method="analytic", model=4)
    for name, ref in (("platform_l_mean", ix["platform_l"].mean()), ("platform_a_mean", ix["platform_a"].mean()),
                      ("platform_l_max", ix["platform_l"].max()),
                      ("rho_l_terminal_mean", ix["rho_l_terminal"].mean()),
                      ("rho_a_terminal_mean", ix["rho_a_terminal"].mean()),
                      ("etac_l_total_mean", ix["etac_l_total"].mean())):
        assert float(point[name]) == pytest.approx(float(ref), rel=1e-12), name
    assert np.allclose(point["rho_l_mean"].values, ix["rho_l"].mean("pose").values, rtol=1e-12)


def test_tolerance_scaling_is_linear_and_leaves_rho_and_the_workspace(grid):
    # closed form: every index is linear in the tolerances (sigma = T / 6), rho is a ratio of them
    valid = grid.sel(a=[380.0, 420.0])
    for f in (0.5, 2.0):
        ratio = valid["platform_l_mean"].sel(tolerance_scale=f) / valid["platform_l_mean"].sel(tolerance_scale=1.0)
        assert np.allclose(ratio, f, rtol=1e-12)
        ratio = valid["platform_a_max"].sel(tolerance_scale=f) / valid["platform_a_max"].sel(tolerance_scale=1.0)
        assert np.allclose(ratio, f, rtol=1e-12)
        for name in ("rho_l_terminal_mean", "rho_a_mean"):
            assert np.allclose(valid[name].sel(tolerance_scale=f), valid[name].sel(tolerance_scale=1.0),
                               rtol=1e-10, atol=1e-13)
    assert "tolerance_scale" not in grid["workspace_volume"].dims


def test_mirror_layout_gives_mirrored_limb_deviations(grid):
    # limbs 1 and 2 are mirror images (x -> -x) and the workspace grid is symmetric in psi
    valid = grid.sel(a=[380.0, 420.0], tolerance_scale=1.0)
    assert np.allclose(valid["rho_l_mean"].sel(limb=1), valid["rho_l_mean"].sel(limb=2), rtol=1e-9)


def test_monte_carlo_option_and_rejections():
    ds = pe.sweep("2pru-1prs", {"rb": [140.0]}, samples=2000, mc_poses=8, workspace=WORKSPACE)
    assert ds["platform_l_mc_mean"].dims == ("rb",)
    # the paper's mean-norm estimator is below the RMS (0.84..0.92 of it)
    assert 0.75 < (ds["platform_l_mc_mean"] / ds["platform_l_mean"]).item() < 1.0
    for kwargs, match in (({"params": {"nosuch": [1.0]}}, "params.nosuch"),
                          ({"params": {"ra": []}}, "params.ra"),
                          ({"params": {"ra": [1.0, float("nan")]}}, "params.ra"),
                          ({"params": {"ra": [300.0, 300.0]}}, "repeats"),
                          ({"tolerance_scale": [0.0, 1.0]}, "tolerance_scale"),
                          ({"samples": 0}, "samples"),
                          ({"params": {"ra": [300.0]}, "model": 7}, "model")):
        with pytest.raises(InputError, match=match):
            pe.sweep("2pru-1prs", **kwargs)
    with pytest.raises(PresetError):
        pe.sweep("no-such-head", {"ra": [300.0]})


def test_cli_sweep_writes_dataset_and_figure(tmp_path, capsys):
    out = tmp_path / "sweep"
    code = run(["sweep", "--param", "ra=290:310:20", "--param", "a=120,400", "--tolerance-scale", "1,2",
                "--grid-step", "12", "--rays", "16", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "4 design point(s), 2 invalid" in captured.out
    ds = xr.open_dataset(out / "sweep.nc")
    assert ds["workspace_volume"].dims == ("ra", "a") and ds["reason"].dtype.kind in "UO"
    assert (out / "figures" / "sweep.png").stat().st_size > 10_000
    ds.close()
    fig = plot_sweep(pe.sweep("2pru-1prs", {"a": [380.0, 400.0]}, workspace=WORKSPACE))   # one swept field
    assert len(fig.axes) == 4
