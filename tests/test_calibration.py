"""Kinematic calibration (pkmerror.calibration) on simulated heads.

Independent routes: the base-parameter truth from a plain least-squares projection of the error
model's columns; measurements from the exact perturbed mechanism (pkmerror.exact); held-out poses
never seen by the identification; observability indices on a diagonal matrix.
"""

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.calibration import (calibrate, calibration_toml, identifiability, load_calibration,
                                  observability_indices, select_poses, simulate_measurements)
from pkmerror.errors_base import InputError

NOISE = np.array([0.002] * 3 + [5e-6] * 3)


@pytest.fixture(scope="module")
def workspace(head):
    return pe.reachable_workspace(head).poses


@pytest.fixture(scope="module")
def labels(head):
    return pe.source_errors(head) + ("dq_1", "dq_2", "dq_3")


@pytest.fixture(scope="module")
def true_errors(head, labels):
    rng = np.random.default_rng(8380)
    return dict(zip(labels, rng.standard_normal(len(labels)) * head.tolerances.sigma(labels)))


@pytest.fixture(scope="module")
def design(head, workspace):
    poses, _, _ = select_poses(head, 50, candidates=workspace[::7])
    return poses


@pytest.fixture(scope="module")
def held_out(workspace):
    return workspace[np.random.default_rng(2).choice(len(workspace), 30, replace=False)]


def _stacked(head, poses, labels):
    em = pe.ErrorModel(head, 4)
    E = np.concatenate([em.error_coefficients(*poses.T), em.offset_coefficients(*poses.T)], axis=-1)
    return E


def test_noise_free_first_order_identifies_base_parameters_to_1e9(head, workspace, labels, true_errors, held_out):
    rng = np.random.default_rng(11)
    poses = workspace[rng.choice(len(workspace), 40, replace=False)]
    measured = simulate_measurements(head, true_errors, poses, method="linear")
    cal = calibrate(head, poses, measured, weights=1 / NOISE, method="linear", snr_floor=0.0)
    # Truth: project the non-base columns on the base columns (plain lstsq on the scaled, weighted model).
    E = _stacked(head, poses, labels)
    scale = head.tolerances.sigma(labels)
    A = (E * (1 / NOISE)[None, :, None] * scale).reshape(-1, len(labels))
    base = [labels.index(b) for b in cal.base]
    rest = [i for i in range(len(labels)) if i not in base]
    K, *_ = np.linalg.lstsq(A[:, base], A[:, rest], rcond=None)
    theta = np.array([true_errors[k] for k in labels])
    beta = theta[base] + (scale[base][:, None] * K / scale[rest][None, :]) @ theta[rest]
    assert np.max(np.abs(cal.base_values - beta)) < 1e-9
    # The dependencies are structural: held-out poses are predicted to round-off as well.
    truth = simulate_measurements(head, true_errors, held_out, method="linear")
    assert np.max(np.abs(cal.predict(held_out) - truth)) < 1e-9
    assert 30 < cal.identifiability.rank < len(labels)


def test_exact_measurements_with_noise_predict_held_out_poses_within_the_noise(head, design, held_out, true_errors):
    measured = simulate_measurements(head, true_errors, design, noise_mm=0.002, noise_rad=5e-6, seed=1)
    check = simulate_measurements(head, true_errors, held_out, noise_mm=0.002, noise_rad=5e-6, seed=2)
    cal = calibrate(head, design, measured, weights=1 / NOISE)
    assert cal.method == "exact" and cal.info["nfev"] >= 1
    result = cal.validate(held_out, check)
    # Before: the head's errors are several times the noise; after: the noise is what is left.
    assert np.all(result.rms_before.values > 3 * NOISE)
    assert np.all(result.after_over_noise.values < 1.3)
    assert np.all(cal.residual_after < 1.2 * NOISE)
    # A head without errors would leave only noise: the identified errors are not fitting noise alone.
    assert set(cal.errors) == set(cal.identifiability.labels)
    assert all(cal.errors[k] == 0.0 for k in cal.identifiability.labels if k not in cal.base)


def test_exact_iteration_removes_the_nonlinear_residual(head, design, true_errors):
    # Ten times the tolerances: second-order effects are well above round-off; the exact least squares
    # starting from the first-order solution must reduce the fit cost several fold.
    big = {k: 10 * v for k, v in true_errors.items()}
    measured = simulate_measurements(head, big, design)
    cal = calibrate(head, design, measured, weights=1 / NOISE)
    assert cal.info["cost"] < 0.2 * cal.info["cost_linear_start"]


def test_merged_and_unobservable_errors(head, design):
    ident = identifiability(head, design, 1 / NOISE, snr_floor=0.0)
    col = {lbl: ident.transfer[:, i] for i, lbl in enumerate(ident.labels)}
    # Exact duplicates: the slides along the R and U1 axes (both e_y), and the rail's z shift with the
    # actuator zero offset (vertical rails): identical columns, so they act identically.
    for a, b in [("dz_1_2", "dz_1_3"), ("dz_2_2", "dz_2_3"), ("dz_1_0", "dq_1"), ("dz_3_0", "dq_3")]:
        assert np.allclose(col[a], col[b], atol=1e-9)
        assert a in ident.merged or b in ident.merged
    # Seen only through the couples, which model 4 with L = 1 mm weighs 1 against mm-forces: invisible
    # at the noise of a laser tracker.
    noisy = identifiability(head, design, 1 / NOISE, snr_floor=1.0)
    assert {"da_1_2", "da_2_2"} <= set(noisy.unobservable)
    assert noisy.rank < ident.rank
    assert len(ident.explain()) == len(ident.labels) - ident.rank


def test_observability_indices_closed_form():
    o = observability_indices([4.0, 2.0, 1.0], n_poses=4)
    assert o["O1"] == pytest.approx(2.0 / 2.0)
    assert o["O2"] == pytest.approx(0.25)
    assert o["O3"] == pytest.approx(1.0)
    assert o["O4"] == pytest.approx(0.25)
    assert o["O5"] == pytest.approx(1.0 / 1.75)


def test_d_optimal_poses_beat_random_ones(head, workspace):
    candidates = workspace[::11]
    poses, idx, logdet = select_poses(head, 25, candidates=candidates)
    assert len(set(idx)) == 25 and np.all(np.diff(logdet) > 0)
    ident = identifiability(head, candidates, 1 / NOISE, snr_floor=0.0)

    def logdet_of(p):
        E = _stacked(head, p, ident.labels)
        cols = [ident.labels.index(b) for b in ident.base]
        M = (E[..., cols] * (1 / NOISE)[None, :, None] * ident.scale[cols]).reshape(-1, len(cols))
        return np.linalg.slogdet(M.T @ M + 1e-9 * np.eye(len(cols)) * np.mean(np.sum(M ** 2, 0)))[1]

    chosen = logdet_of(poses)
    rng = np.random.default_rng(4)
    for _ in range(3):
        random = logdet_of(candidates[rng.choice(len(candidates), 25, replace=False)])
        assert chosen > random


def test_toml_export_round_trip(head, design, true_errors, tmp_path):
    measured = simulate_measurements(head, true_errors, design, method="linear")
    cal = calibrate(head, design, measured, weights=1 / NOISE, method="linear")
    path = tmp_path / "calibration.toml"
    path.write_text(calibration_toml(cal))
    loaded = load_calibration(path, head)
    assert loaded == {k: v for k, v in cal.errors.items() if v != 0.0}
    other = pe.load_mechanism("2pru-1prs", ra=310.0)
    with pytest.raises(InputError, match="preset_hash"):
        load_calibration(path, other)


@pytest.mark.parametrize("kwargs, field", [
    (dict(measured_twists=np.zeros((3, 5))), "measured_twists"),
    (dict(measured_twists=np.full((3, 6), np.nan)), "measured_twists"),
    (dict(weights=[1, 1, 1, 1, 1, -1]), "weights"),
    (dict(method="magic"), "method"),
])
def test_bad_input(head, kwargs, field):
    args = dict(poses=np.array([[520.8, 0.0, 0.0]] * 3), measured_twists=np.zeros((3, 6)))
    args.update(kwargs)
    with pytest.raises(InputError) as info:
        calibrate(head, **args)
    assert str(info.value).startswith(field)


def test_cli_calibrate(head, design, true_errors, tmp_path, capsys):
    import pandas as pd

    from pkmerror.cli import run

    measured = simulate_measurements(head, true_errors, design, noise_mm=0.002, noise_rad=5e-6, seed=3)
    frame = pd.DataFrame(np.hstack([design, measured]), columns=["z", "psi_rad", "theta_rad", "dx", "dy", "dz", "da", "db", "dg"])
    csv = tmp_path / "m.csv"
    frame.to_csv(csv, index=False)
    out = tmp_path / "out"
    assert run(["calibrate", str(csv), "--out", str(out), "--method", "linear"]) == 0
    for name in ("identified_errors.csv", "calibration.toml", "calibrated_head.toml", "residuals.csv",
                 "identifiability.txt", "calibration.nc", "summary.txt"):
        assert (out / name).is_file()
    assert pe.load_mechanism(str(out / "calibrated_head.toml")).preset_hash() == head.preset_hash()
    loaded = load_calibration(out / "calibration.toml", head)
    table = pd.read_csv(out / "identified_errors.csv")
    assert set(loaded) <= set(table.label[table.status == "base"])
    residuals = pd.read_csv(out / "residuals.csv")
    assert np.all(residuals.holdout_rms_after < 1.5 * residuals.noise)
    # Bad input: a missing column and a NaN, one line each, exit 2.
    frame.drop(columns=["dg"]).to_csv(tmp_path / "missing.csv", index=False)
    bad = frame.copy()
    bad.loc[3, "dz"] = np.nan
    bad.to_csv(tmp_path / "nan.csv", index=False)
    capsys.readouterr()
    assert run(["calibrate", str(tmp_path / "missing.csv"), "--out", str(out)]) == 2
    assert run(["calibrate", str(tmp_path / "nan.csv"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "dg" in err[0] and "row 4 column dz" in err[1]
