"""The drawing's geometry equals the kinematics (closed forms of model.md §1-2, not pictures), the
error ellipsoid is the analytic covariance (symmetry, sampling), and the figures / CLI run."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pkmerror as pe
from pkmerror.plots.drawing import JOINT_MARKERS, animate_head, draw_head, head_geometry
from pkmerror.toolpath import P9973_CHI2

RA, RB, A_LINK = 300.0, 150.0, 400.0


def closed_form(z, psi, theta):
    """model.md §2 for the default 2PRU-1PRS head (vertical rails): o', R, A, B, q, M."""
    cp, sp, ct, st_ = np.cos(psi), np.sin(psi), np.cos(theta), np.sin(theta)
    u = np.array([cp, 0.0, -sp])
    v = np.array([sp * st_, ct, cp * st_])
    w = np.array([sp * ct, -st_, cp * ct])
    p = np.array([-RB * sp * st_, 0.0, z])
    A = np.array([[RA, 0, 0], [-RA, 0, 0], [0, RA, 0]], dtype=float)
    B = np.array([p + RB * u, p - RB * u, p + RB * v])
    q = np.array([
        z - RB * sp - np.sqrt(A_LINK**2 - (RA - RB * cp + RB * sp * st_) ** 2),
        z + RB * sp - np.sqrt(A_LINK**2 - (RA - RB * cp - RB * sp * st_) ** 2),
        z + RB * cp * st_ - np.sqrt(A_LINK**2 - (RA - RB * ct) ** 2),
    ])
    M = A + q[:, None] * np.array([0.0, 0.0, 1.0])
    return dict(p=p, R=np.stack([u, v, w], axis=-1), A=A, B=B, q=q, M=M)


@settings(max_examples=25, deadline=None)
@given(z=st.floats(440.0, 620.0), psi=st.floats(-0.5, 0.5), theta=st.floats(-0.5, 0.5))
def test_geometry_equals_closed_form_kinematics(head, z, psi, theta):
    g = head_geometry(head, z, psi, theta)
    ref = closed_form(z, psi, theta)
    for k in range(3):
        np.testing.assert_allclose(g.points[f"A{k + 1}"], ref["A"][k], atol=1e-9)
        np.testing.assert_allclose(g.points[f"B{k + 1}"], ref["B"][k], atol=1e-9)
        np.testing.assert_allclose(g.points[f"M{k + 1}"], ref["M"][k], atol=1e-9)
    np.testing.assert_allclose(g.points["o'"], ref["p"], atol=1e-9)
    np.testing.assert_allclose(g.points["O"], 0.0)
    # Links join M_i to B_i and have length a; the platform polygon is B1 B2 B3; the base A1 A2 A3.
    np.testing.assert_allclose(g.segments["link"], np.stack([ref["M"], ref["B"]], axis=1), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(np.diff(g.segments["link"], axis=1)[:, 0], axis=-1), A_LINK, rtol=1e-12)
    np.testing.assert_allclose(g.segments["platform"][:, 0], ref["B"], atol=1e-9)
    np.testing.assert_allclose(g.segments["base"][:, 0], ref["A"], atol=1e-12)
    # Rails: vertical, from A_i over the stroke 0..300 mm; the slider is centred on M_i along the rail.
    np.testing.assert_allclose(g.segments["rail"][:, 0], ref["A"], atol=1e-12)
    np.testing.assert_allclose(g.segments["rail"][:, 1], ref["A"] + [0.0, 0.0, 300.0], atol=1e-12)
    np.testing.assert_allclose(g.segments["slider"].mean(axis=1), ref["M"], atol=1e-9)
    # Frames: O-xyz is the identity; o'-uvw is R = [u v w] at o'.
    frames = {f.label: f for f in g.frames}
    np.testing.assert_allclose(frames["O-xyz"].axes, np.eye(3))
    np.testing.assert_allclose(frames["o'-uvw"].axes, ref["R"], atol=1e-12)
    np.testing.assert_allclose(frames["o'-uvw"].origin, ref["p"], atol=1e-9)
    assert frames["o'-uvw"].axis_names == ("u", "v", "w")


def test_joints_by_type_and_axes(head, head3):
    g = head_geometry(head, 530.0, 0.2, -0.1)
    ref = closed_form(530.0, 0.2, -0.1)
    kinds = [(j.limb, j.kind) for j in g.joints]
    assert kinds == [(1, "P"), (1, "R"), (1, "U"), (2, "P"), (2, "R"), (2, "U"), (3, "P"), (3, "R"), (3, "S")]
    by = {(j.limb, j.kind): j for j in g.joints}
    ey, ex = np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])
    for k in (1, 2):
        np.testing.assert_allclose(by[(k, "P")].position, ref["M"][k - 1], atol=1e-9)
        np.testing.assert_allclose(by[(k, "R")].axes[0], ey)
        np.testing.assert_allclose(by[(k, "U")].position, ref["B"][k - 1], atol=1e-9)
        # U1 parallel to e_y, U2 along u (model.md §1)
        np.testing.assert_allclose(by[(k, "U")].axes, np.stack([ey, ref["R"][:, 0]]), atol=1e-12)
    s = by[(3, "S")]
    np.testing.assert_allclose(s.position, ref["B"][2], atol=1e-9)
    np.testing.assert_allclose(s.axes[0], ex)                        # S1 parallel to the R axis e_x
    np.testing.assert_allclose(s.axes[2], ref["R"][:, 1], atol=1e-12)  # S3 along v
    np.testing.assert_allclose(s.axes[1] @ s.axes[0], 0.0, atol=1e-12)  # S2 normal to both
    np.testing.assert_allclose(s.axes[1] @ s.axes[2], 0.0, atol=1e-12)
    assert len(set(JOINT_MARKERS.values())) == 4
    g3 = head_geometry(head3, 520.0, 0.1, 0.1)
    assert [j.kind for j in g3.joints] == ["P", "R", "S"] * 3


@pytest.mark.parametrize("limb", [1, 2, 3])
def test_slot_frames_are_the_limb_frames(head, limb):
    kin = head.inverse_kinematics(550.0, -0.25, 0.15)
    g = head_geometry(head, 550.0, -0.25, 0.15, frames_limb=limb)
    slots = [f for f in g.frames if f.label.startswith(f"{{{limb},")]
    ref = closed_form(550.0, -0.25, 0.15)
    assert len(slots) == kin.frames[limb - 1].shape[0]
    for j, f in enumerate(slots):
        np.testing.assert_allclose(f.origin, kin.frames[limb - 1][j, :3, 3])
        np.testing.assert_allclose(f.axes, kin.frames[limb - 1][j, :3, :3])
        np.testing.assert_allclose(f.axes.T @ f.axes, np.eye(3), atol=1e-12)
        assert np.linalg.det(f.axes) == pytest.approx(1.0)
    # Where the frames sit (model.md §4.1): base at O, slider and link at M, U/S bodies at B, last at o'.
    origins = [f.origin for f in slots]
    np.testing.assert_allclose(origins[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(origins[1], ref["M"][limb - 1], atol=1e-9)
    np.testing.assert_allclose(origins[2], ref["M"][limb - 1], atol=1e-9)
    for o in origins[3:-1]:
        np.testing.assert_allclose(o, ref["B"][limb - 1], atol=1e-9)
    np.testing.assert_allclose(origins[-1], ref["p"], atol=1e-9)
    # slider frame z = rail; link frame x = link direction
    np.testing.assert_allclose(slots[1].axes[:, 2], [0.0, 0.0, 1.0], atol=1e-12)
    link = (ref["B"][limb - 1] - ref["M"][limb - 1]) / A_LINK
    np.testing.assert_allclose(slots[2].axes[:, 0], link, atol=1e-9)


def test_ellipsoid_is_the_analytic_covariance(head, rng):
    pose = (540.0, 0.3, -0.2)
    g = head_geometry(head, *pose, ellipsoid=True)
    ell = g.ellipsoid
    # Mirror symmetry x -> -x of the head maps (psi, theta) to (-psi, theta) (model.md §1).
    mirrored = head_geometry(head, pose[0], -pose[1], pose[2], ellipsoid=True).ellipsoid
    P = np.diag([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(P @ ell.covariance @ P, mirrored.covariance, rtol=1e-9, atol=1e-16)
    # Sampling: errors N(0, (T/6)^2) through E and E_q give the same covariance.
    em = pe.ErrorModel(head, model=4)
    c = em.evaluate(head.inverse_kinematics(*pose))
    n = 40_000
    eps = head.tolerances.sample(em.labels, n, rng)
    dq = head.tolerances.sample(em.offset_labels, n, rng)
    dp = eps @ c.E[:3].T + dq @ c.Eq[:3].T
    sample = np.cov(dp.T)
    np.testing.assert_allclose(sample, ell.covariance, atol=0.03 * np.abs(ell.covariance).max())
    # Semi-axes: chi-square (3 dof, 0.9973) quantile on the eigenvalues; surface on that ellipsoid.
    np.testing.assert_allclose(ell.semi_axes**2, P9973_CHI2 * np.linalg.eigvalsh(ell.covariance), rtol=1e-10)
    assert ell.probability == pytest.approx(0.9973, abs=1e-6)
    x = (ell.surface - ell.center) / ell.scale
    quad = np.einsum("...i,ij,...j->...", x, np.linalg.inv(ell.covariance), x)
    np.testing.assert_allclose(quad, P9973_CHI2, rtol=1e-8)
    # The magnification is a 1-2-5 number and is printed on the drawing.
    mantissa = ell.scale / 10 ** np.floor(np.log10(ell.scale))
    assert mantissa in (1.0, 2.0, 5.0)
    assert f"x{ell.scale:g}" in ell.label


def test_unreachable_pose_has_no_ellipsoid(head):
    g = head_geometry(head, 520.0, np.radians(80.0), np.radians(60.0), ellipsoid=True)
    assert not g.feasible and "unreachable" in g.reason
    assert g.ellipsoid is None and any("no error ellipsoid" in n for n in g.notes)


def test_bad_input(head):
    with pytest.raises(pe.InputError, match="--frames"):
        head_geometry(head, 520.0, 0.0, 0.0, frames_limb=4)
    with pytest.raises(pe.InputError, match="one pose"):
        head_geometry(head, [520.0, 530.0], 0.0, 0.0)


def test_figures_render(head, head3, tmp_path):
    import matplotlib.pyplot as plt

    for h in (head, head3):
        fig = draw_head(h, 540.0, 0.2, -0.1, frames_limb=2, ellipsoid=True, tool_length=80.0)
        fig.savefig(tmp_path / f"{h.name}.png", dpi=40)
        plt.close(fig)
        assert (tmp_path / f"{h.name}.png").stat().st_size > 1000
    out = animate_head(head, [[520.0, 0.0, 0.0], [540.0, 0.2, 0.1], [560.0, -0.2, 0.1]], tmp_path / "a.gif",
                       dpi=30, figsize=(3, 3))
    from PIL import Image

    assert Image.open(out).n_frames == 3


def test_cli_draw(tmp_path):
    from pkmerror.cli import run

    out = tmp_path / "head.png"
    assert run(["draw", "520", "-10", "5", "--frames", "3", "--ellipsoid", "--out", str(out)]) == 0
    assert out.stat().st_size > 1000
    assert run(["draw", "520", "-10", "5", "--frames", "4", "--out", str(out)]) == 2
    assert run(["draw", "--out", str(out)]) == 2
    path = tmp_path / "p.csv"
    path.write_text("z,psi,theta\n520,0,0\n540,-10,5\n")
    assert run(["draw", "--animate", str(path), "--out", str(tmp_path / "a.png")]) == 2
