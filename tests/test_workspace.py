"""Reachable workspace (model.md §8): checked against the reference values, an independent
closed form of the boundary, a quasi-Monte-Carlo volume, the mirror symmetry psi -> -psi and
direct feasibility of the inverse kinematics."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq
from scipy.stats import qmc

import pkmerror as pe
from pkmerror.errors_base import InputError
from pkmerror.workspace import Workspace, WorkspaceWarning, _interpolate_boundary, reachable_workspace

# Small settings for the claims that do not need the reference resolution.
SMALL = dict(slices=5, slice_width=60.0, rays=24, grid_step_deg=5.0)


@pytest.fixture(scope="module")
def reference(head):
    """The reference settings of model.md §8 (15 x 20 mm slices, 72 rays, 45 deg cap, 2 deg grid)."""
    return reachable_workspace(head)


@pytest.fixture(scope="module")
def small(head):
    return reachable_workspace(head, **SMALL)


def test_reference_values(head, reference):
    ws = reference
    # spec README: slice centres 380.8 ... 660.8 mm, volume ~331.2 mm rad^2, 13 534 grid poses
    assert ws.z_slices.shape == (15,)
    assert ws.z_slices[0] == pytest.approx(380.81, abs=0.01)
    assert ws.z_slices[-1] == pytest.approx(660.81, abs=0.01)
    assert np.allclose(np.diff(ws.z_slices), 20.0)
    assert ws.volume == pytest.approx(331.2, rel=0.01)
    assert abs(ws.n_poses - 13534) <= 0.01 * 13534
    assert ws.boundary.shape == (15, 72) and ws.capped.shape == (15, 72)
    assert ws.star_shaped
    assert np.degrees(ws.boundary[ws.mid_slice, 0]) == pytest.approx(39.6, abs=0.05)
    # the volume is the sum of the slice areas times dz, each area the polar sum of model.md §8
    dphi = 2 * np.pi / 72
    assert np.allclose(ws.slice_areas, 0.5 * np.sum(ws.boundary**2, axis=1) * dphi)
    assert ws.volume == pytest.approx(20.0 * ws.slice_areas.sum())
    assert np.allclose(ws.ray_angles, np.radians(5.0 * np.arange(72)))


def test_mid_height_boundary_closed_form(head, reference):
    """Along +psi at theta = 0 the U1 joint of limb 1 binds: with vertical rails and
    l_1 = (-sin b, 0, cos b), sin b = (ra - rb cos psi) / a, theta_R = b(0) - b(psi) and
    theta_U1 = psi - theta_R (model.md §2), so the boundary solves psi + b(psi) - b(0) = 45 deg."""
    ra, rb, a = head.ra, head.rb, head.a

    def beta(psi):
        return math.asin((ra - rb * math.cos(psi)) / a)

    limit = math.radians(45.0)
    psi_star = brentq(lambda p: p + beta(p) - beta(0.0) - limit, 0.1, limit, xtol=1e-14)
    middle = [k for k in range(15) if abs(reference.z_slices[k] - head.z_home) < 1.0]
    assert middle == [reference.mid_slice]
    assert reference.boundary[reference.mid_slice, 0] == pytest.approx(psi_star, abs=2e-9)
    # by the mirror symmetry limb 2 binds at -psi (ray at 180 deg) at the same radius
    assert reference.boundary[reference.mid_slice, 36] == pytest.approx(psi_star, abs=2e-9)


def test_volume_against_quasi_monte_carlo(head, reference):
    """Sobol points in z_home +- 150 mm x the disc rho <= 45 deg: the feasible fraction times the
    cylinder volume must agree with the sliced estimate within a few per cent."""
    cap = math.radians(45.0)
    points = qmc.Sobol(d=3, scramble=True, seed=8380).random_base2(m=16)
    z = head.z_home - 150.0 + 300.0 * points[:, 0]
    psi = cap * (2 * points[:, 1] - 1)
    theta = cap * (2 * points[:, 2] - 1)
    in_disc = np.hypot(psi, theta) <= cap
    feasible = head.inverse_kinematics(z, psi, theta).feasible & in_disc
    box = 300.0 * (2 * cap) ** 2
    volume_qmc = box * feasible.mean()
    assert reference.volume == pytest.approx(volume_qmc, rel=0.02)
    # without the disc restriction the feasible set is larger (spec README: ~345 mm rad^2, the cap
    # cuts off the diagonal corners, ~4 %)
    unrestricted = box * head.inverse_kinematics(z, psi, theta).feasible.mean()
    assert 1.02 < unrestricted / reference.volume < 1.07


def test_every_grid_pose_feasible(head, reference):
    k = head.inverse_kinematics(reference.poses[:, 0], reference.poses[:, 1], reference.poses[:, 2])
    assert np.all(k.feasible)
    assert np.allclose(reference.poses[:, 0], reference.z_slices[reference.pose_slice])


def test_grid_poses_are_exactly_the_feasible_nodes_inside(head, small):
    """Scalar re-derivation of the sample rule: nodes of linspace(-cap, cap) inside the boundary
    (linear in the polar angle between the two neighbouring rays) and feasible."""
    ws = small
    nodes = np.radians(np.linspace(-45.0, 45.0, 19))
    step = 2 * math.pi / ws.ray_angles.size
    expected = []
    for s, z in enumerate(ws.z_slices):
        for psi in nodes:
            for theta in nodes:
                angle = math.atan2(theta, psi) % (2 * math.pi)
                j = int(angle // step)
                t = angle / step - j
                rho_b = (1 - t) * ws.boundary[s, j % ws.ray_angles.size] + t * ws.boundary[s, (j + 1) % ws.ray_angles.size]
                if math.hypot(psi, theta) <= rho_b + 1e-9 and bool(head.inverse_kinematics(z, psi, theta).feasible):
                    expected.append((z, psi, theta))
    expected = np.array(expected)
    assert ws.poses.shape == expected.shape
    assert np.allclose(np.sort(ws.poses.view("f8,f8,f8"), axis=0).view(float),
                       np.sort(expected.view("f8,f8,f8"), axis=0).view(float), atol=1e-12)


@pytest.mark.parametrize("preset", ["2pru-1prs", "3prs"])
def test_boundary_feasible_and_just_outside_infeasible(preset):
    head = pe.load_mechanism(preset)
    ws = reachable_workspace(head, **SMALL)
    z = np.broadcast_to(ws.z_slices[:, None], ws.boundary.shape)
    c, s = np.cos(ws.ray_angles), np.sin(ws.ray_angles)
    on = head.inverse_kinematics(z, ws.boundary * c, ws.boundary * s).feasible
    assert np.all(on[ws.centre_feasible])
    outside = ws.boundary + 1e-6
    off = head.inverse_kinematics(z, outside * c, outside * s).feasible
    measured = ws.centre_feasible[:, None] & ~ws.capped
    assert measured.sum() > 0
    assert not np.any(off[measured])
    assert np.allclose(ws.boundary[ws.capped], math.radians(45.0))
    assert ws.capped.sum() > 0        # the cap binds somewhere on both heads


def test_mirror_symmetry_psi(small):
    """x -> -x swaps limbs 1 and 2 and maps (psi, theta) -> (-psi, theta): ray k <-> ray rays/2 - k."""
    rays = small.ray_angles.size
    mirrored = small.boundary[:, (rays // 2 - np.arange(rays)) % rays]
    assert np.allclose(small.boundary, mirrored, atol=2e-9)
    assert np.array_equal(small.capped, small.capped[:, (rays // 2 - np.arange(rays)) % rays])
    # theta -> -theta is NOT a symmetry (limb 3 sits on +y): guard against a trivially round result
    flipped = small.boundary[:, (-np.arange(rays)) % rays]
    assert np.max(np.abs(small.boundary - flipped)) > 1e-2


def test_broken_star_shape_is_reported(head):
    """Slices beyond the stroke have an infeasible centre: flagged, warned, area 0, others intact."""
    with pytest.warns(WorkspaceWarning, match="infeasible"):
        ws = reachable_workspace(head, slices=5, slice_width=100.0, rays=12, grid_step_deg=9.0)
    assert ws.centre_feasible.tolist() == [False, True, True, True, False]
    assert not ws.star_shaped
    assert np.all(ws.boundary[~ws.centre_feasible] == 0.0)
    assert np.all(ws.slice_areas[~ws.centre_feasible] == 0.0)
    assert np.all(ws.slice_areas[ws.centre_feasible] > 0.0)
    assert not np.any(np.isin(ws.pose_slice, np.nonzero(~ws.centre_feasible)[0]))


def test_reference_search_raises_no_warning(head):
    with warnings.catch_warnings():
        warnings.simplefilter("error", WorkspaceWarning)
        reachable_workspace(head, slices=3, slice_width=100.0, rays=12, grid_step_deg=9.0)


def test_netcdf_round_trip(tmp_path, head, small):
    path = small.save(tmp_path / "ws.nc")
    back = Workspace.load(path)
    for name in ("poses", "pose_slice", "z_slices", "ray_angles", "boundary", "capped", "slice_areas",
                 "centre_feasible", "star_violation"):
        original, loaded = getattr(small, name), getattr(back, name)
        assert loaded.dtype.kind == original.dtype.kind, name
        assert np.array_equal(original, loaded), name
    assert back.volume == small.volume
    assert back.settings == small.settings
    assert back.head == head.name and back.preset_hash == head.preset_hash()
    assert back.preset_toml == head.preset_toml()
    ds = small.to_dataset()
    assert set(ds.sizes) == {"slice", "ray", "pose"}
    assert ds.sizes["pose"] == small.n_poses
    assert ds["boundary"].attrs["units"] == "rad" and ds["z_slice"].attrs["units"] == "mm"
    assert ds["z"].attrs["units"] == "mm" and ds["slice_area"].attrs["units"] == "rad^2"
    assert ds.attrs["volume_units"] == "mm rad^2"
    # the loaded preset rebuilds the same head
    rebuilt_path = tmp_path / "preset.toml"
    rebuilt_path.write_text(back.preset_toml)
    assert pe.load_mechanism(str(rebuilt_path)).preset_hash() == back.preset_hash


@pytest.mark.parametrize("kwargs, field", [
    (dict(slices=0), "slices"), (dict(slices=2.5), "slices"), (dict(rays=3), "rays"),
    (dict(slice_width=-1.0), "slice_width"), (dict(slice_width=float("nan")), "slice_width"),
    (dict(cap_deg=0.0), "cap_deg"), (dict(cap_deg=120.0), "cap_deg"),
    (dict(grid_step_deg=0.0), "grid_step_deg"), (dict(bisection_tol=0.0), "bisection_tol"),
])
def test_bad_settings(head, kwargs, field):
    with pytest.raises(InputError, match=field):
        reachable_workspace(head, **kwargs)


def test_load_missing_file(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        Workspace.load(tmp_path / "nothing.nc")


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=4, max_size=12), st.floats(-10.0, 10.0))
def test_interpolation_is_linear_between_rays(values, angle):
    boundary = np.array([values])
    rays = boundary.shape[1]
    at_rays = _interpolate_boundary(boundary, 2 * np.pi * np.arange(rays) / rays)
    assert np.allclose(at_rays, boundary)
    rho = _interpolate_boundary(boundary, np.array(angle))[0]
    assert min(values) - 1e-12 <= rho <= max(values) + 1e-12
    # periodic in the polar angle
    assert _interpolate_boundary(boundary, np.array(angle + 2 * np.pi))[0] == pytest.approx(rho, abs=1e-9)


def test_plot(small):
    from matplotlib.figure import Figure

    from pkmerror.plots.workspace import plot_workspace

    fig = plot_workspace(small, show_poses=True)
    assert isinstance(fig, Figure)
    labels = " ".join(ax.get_xlabel() + ax.get_ylabel() for ax in fig.axes)
    assert "(deg)" in labels and "(mm)" in labels
    flat = fig.axes[0]
    # one closed curve per slice plus the cap circle and the grid poses
    assert len(flat.lines) == small.z_slices.size + 2


def test_cli(tmp_path, capsys):
    from pkmerror.cli import run

    out = tmp_path / "out"
    code = run(["workspace", "--out", str(out), "--slices", "3", "--slice-width", "100", "--rays", "12",
                "--grid-step", "9"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert (out / "workspace.nc").is_file() and (out / "figures" / "workspace.png").is_file()
    assert "volume" in captured.out and "grid poses" in captured.out and "mid-height" in captured.out
    ws = Workspace.load(out / "workspace.nc")
    assert ws.settings["slices"] == 3 and ws.ray_angles.size == 12
    assert f"{ws.volume:.4f}" in captured.out

    assert run(["workspace", "--help"]) == 0
    capsys.readouterr()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with_out = ["workspace", "--out", str(out)]
    for args in (with_out + ["--slices", "0"], with_out + ["--rays", "2"], with_out + ["--cap", "100"],
                 with_out + ["--slice-width", "-5"], with_out + ["--grid-step", "nan"],
                 with_out + ["--mechanism", "nonexistent-head"], ["workspace", "--out", str(blocker)],
                 ["workspace"]):
        code = run(args)
        err = capsys.readouterr().err.strip()
        assert code == 2, (args, err)
        assert len(err.splitlines()) == 1 and err.startswith("pkmerror: error:"), (args, err)
