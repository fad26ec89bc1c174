"""Sobol' indices (pkmerror.globalsens): closed form for linear outputs, and SALib's own pipeline."""

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.errors_base import InputError
from pkmerror.globalsens import saltelli_blocks, sobol_problem

POSES = np.array([[520.8, 0.2, -0.1], [600.0, -0.3, 0.25]])


def _closed_form(head, poses, row, groups=None):
    """E_jk^2 sigma_k^2 / sum_k E_jk^2 sigma_k^2 from the error model directly (per error or summed per group)."""
    em = pe.ErrorModel(head, 4)
    labels = em.labels + em.offset_labels
    E = np.concatenate([em.error_coefficients(*poses.T), em.offset_coefficients(*poses.T)], axis=-1)
    part = (E[:, row, :] * head.tolerances.sigma(labels)) ** 2
    share = part / part.sum(-1, keepdims=True)
    if groups is None:
        return share
    names = list(dict.fromkeys(groups(lbl) for lbl in labels))
    return np.stack([share[:, [groups(lbl) == g for lbl in labels]].sum(-1) for g in names], axis=-1)


def test_first_order_of_a_twist_component_is_the_closed_form(head):
    ds = pe.sobol_indices(head, POSES, output="dz", samples=4096, seed=0)
    assert ds.S1.dims == ("pose", "error") and ds.sizes["error"] == 71
    closed = _closed_form(head, POSES, row=2)
    assert np.allclose(ds.S1_closed_form, closed, rtol=1e-10, atol=1e-15)
    gap = np.abs(ds.S1.values - closed)
    conf = ds.S1_conf.values
    # 71 errors x 2 poses against a 95 % interval: nearly all inside, none far outside.
    assert np.mean(gap <= conf) >= 0.9
    assert np.all(gap <= 2.5 * conf)
    # A linear output of independent inputs has no interactions: ST is the same closed form.
    assert np.all(np.abs(ds.ST.values - closed) <= 0.05)
    assert ds.S1_mean.values == pytest.approx(ds.S1.values.mean(0))


@pytest.mark.parametrize("groups, key", [("limb", lambda lbl: f"limb_{lbl.split('_')[1]}"),
                                         ("kind", lambda lbl: "actuator_offset" if lbl.startswith("dq")
                                          else "orientation" if lbl[:2] in ("da", "db", "dg") else "position")])
@pytest.mark.parametrize("output, row", [("dx", 0), ("db", 4)])
def test_grouped_indices_match_the_closed_form(head, groups, key, output, row):
    ds = pe.sobol_indices(head, POSES, output=output, samples=2048, seed=3, groups=groups)
    assert ds.S1.dims == ("pose", "group")
    closed = _closed_form(head, POSES, row, key)
    assert np.all(np.abs(ds.S1.values - closed) <= ds.S1_conf.values)
    assert np.allclose(closed.sum(-1), 1.0)


def test_same_numbers_as_salib_sample_and_analyze(head):
    from SALib.analyze import sobol as salib_analyze
    from SALib.sample import sobol as salib_sample

    from pkmerror.synthesis import stacked_coefficients

    coefficients, labels = stacked_coefficients(head, POSES)
    problem = sobol_problem(labels, head.tolerances.sigma(labels), "limb")
    samples, seed = 256, 5
    X = salib_sample.sample(dict(problem), samples, calc_second_order=False, seed=seed)
    # The vectorised blocks are SALib's matrix: A rows, B rows, and each AB_k from them.
    xa, xb, membership, names = saltelli_blocks(problem, samples, seed)
    step = len(names) + 2
    assert np.allclose(X[0::step], xa, rtol=0, atol=1e-15) and np.allclose(X[step - 1::step], xb, rtol=0, atol=1e-15)
    ds = pe.sobol_indices(head, POSES, output=["dz", "linear"], samples=samples, seed=seed, groups="limb")
    for p in range(len(POSES)):
        twists = X @ coefficients[p].T
        for name, y in (("dz", twists[:, 2]), ("linear", np.linalg.norm(twists[:, :3], axis=1))):
            ref = salib_analyze.analyze(dict(problem), y, calc_second_order=False, seed=seed + 1)
            got = ds.sel(output=name).isel(pose=p)
            for key in ("S1", "ST", "S1_conf", "ST_conf"):
                assert np.allclose(got[key].values, ref[key], rtol=1e-9, atol=1e-12), (name, key)


def test_norm_outputs_and_volumetric_indices(head):
    ds = pe.sobol_indices(head, POSES, output="all", samples=1024, seed=1)
    assert list(ds.output.values) == ["dx", "dy", "dz", "da", "db", "dg", "linear", "angular"]
    linear = ds.sel(output="linear")
    # Interactions of a norm are non-negative: ST >= S1 up to the estimation error.
    assert np.all(linear.ST.values >= linear.S1.values - linear.S1_conf.values - linear.ST_conf.values - 1e-3)
    assert float(linear.ST.sum("error").min()) >= 0.95
    em = pe.ErrorModel(head, 4)
    E = em.error_coefficients(*POSES.T)
    assert np.allclose(ds.mu_p.values[:68], np.linalg.norm(E[:, :3], axis=1).mean(0))
    assert np.allclose(ds.mu_o.values[:68], np.linalg.norm(E[:, 3:], axis=1).mean(0))
    assert ds.S1_closed_form.dims == ("component", "pose", "error")


@pytest.mark.parametrize("kwargs, field", [
    (dict(output="dq"), "output"),
    (dict(samples=1), "samples"),
    (dict(groups="slot"), "groups"),
    (dict(groups={"a": ["dx_1_0"]}), "groups"),
])
def test_bad_input(head, kwargs, field):
    with pytest.raises(InputError) as info:
        pe.sobol_indices(head, POSES, **kwargs)
    assert str(info.value).startswith(field)


def test_infeasible_pose_is_rejected(head):
    with pytest.raises(InputError, match="poses"):
        pe.sobol_indices(head, [[520.8, 1.5, 0.0]], samples=64)
