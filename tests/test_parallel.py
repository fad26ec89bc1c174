"""The executor seam and the distributed Monte Carlo: serial vs Dask, bit for bit.

The reference is the propagation module's own serial Monte Carlo (``monte_carlo_indices``) and
``propagation_indices``; an independent check of the numbers themselves is the sample RMS
against the closed-form RMS (the model is linear).
"""

import pickle

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.errors_base import InputError
from pkmerror.model import ErrorModel
from pkmerror.parallel import (Executor, _valid_maps, distributed_monte_carlo, distributed_propagation, get_executor,
                               map_chunks, using_executor)
from pkmerror.propagation import analytic_indices, monte_carlo_indices, propagation_indices

SAMPLES = 4096 + 1500          # a full block and a partial one
SEED = 11
#: a reachable pose on a singular surface of J (sigma_min / sigma_max ~ 1e-14, checked below)
SINGULAR_POSE = (723.1342143376942, -0.6750127449975497, 0.9319376056751882)
UNREACHABLE_POSE = (520.0, 0.0, 2.7)


def _square(x):
    return x * x


@pytest.fixture(scope="module")
def poses(head):
    ws = pe.reachable_workspace(head, slices=3, rays=16, grid_step_deg=12.0)
    return ws.poses[::3][:23]


@pytest.fixture(scope="module")
def maps(head, poses):
    return _valid_maps(head, ErrorModel(head, 4), poses, head.tolerances)[0]


@pytest.fixture(scope="module")
def reference(maps):
    return monte_carlo_indices(maps, SAMPLES, SEED)


@pytest.fixture(scope="module")
def cluster():
    """A 2-worker local cluster on loopback, shut down after the module."""
    with get_executor(workers=2) as ex:
        yield ex
    assert ex.client is None


def _same(a, b):
    assert set(a) == set(b)
    for key in a:
        assert np.array_equal(a[key], b[key]), key


# ----------------------------------------------------------------------------------------------
def test_executor_options_are_checked():
    for kwargs in ({"workers": 0}, {"workers": 1.5}, {"workers": True}, {"workers": 2, "scheduler": "tcp://x:1"},
                   {"scheduler": "  "}):
        with pytest.raises(InputError):
            get_executor(**kwargs)
    with pytest.raises(InputError, match="cannot connect"):
        get_executor(scheduler="tcp://127.0.0.1:1", timeout=1.0)
    with pytest.raises(InputError, match="executor"):
        with using_executor("two"):
            pass
    with pytest.raises(InputError, match="unknown key"):
        with using_executor({"threads": 2}):
            pass
    serial = get_executor()
    assert serial.kind == "serial" and serial.client is None and serial.n_workers == 1
    serial.close()


def test_map_chunks_serial_keeps_item_order():
    assert map_chunks(_square, range(7)) == [0, 1, 4, 9, 16, 25, 36]
    assert map_chunks(_square, []) == []


def test_head_pickles_and_behaves_the_same(head):
    copy = pickle.loads(pickle.dumps(head))
    assert copy.preset_hash() == head.preset_hash()
    assert copy.tolerances.to_dict() == head.tolerances.to_dict()
    a = head.inverse_kinematics(540.0, 0.1, -0.2)
    b = copy.inverse_kinematics(540.0, 0.1, -0.2)
    assert np.array_equal(a.q, b.q) and bool(b.feasible)


@pytest.mark.parametrize("chunk_poses, blocks_per_part", [(None, None), (1, 1), (5, 1), (7, 2), (40, 3)])
def test_serial_chunking_is_bit_identical_to_propagation(maps, reference, chunk_poses, blocks_per_part):
    values = distributed_monte_carlo(maps, SAMPLES, SEED, chunk_poses=chunk_poses, blocks_per_part=blocks_per_part)
    _same(values, reference)


def test_truncated_sampling_is_bit_identical(maps):
    ref = monte_carlo_indices(maps, 3000, 2, truncate=True, chunk_poses=3)
    _same(distributed_monte_carlo(maps, 3000, 2, truncate=True, chunk_poses=8), ref)


def test_monte_carlo_rms_matches_the_closed_form(maps, reference):
    # independent of the implementation: the model is linear, so the sample RMS estimates the exact RMS
    exact = analytic_indices(maps)
    for name in ("eta_l", "etac_l", "etac_a", "platform_l"):
        rel = np.abs(reference[name + "_rms"] / exact[name] - 1.0)
        assert rel.max() < 0.04, name          # 5596 samples: the RMS has ~1 % relative noise
    # the paper's mean-norm estimator is 0.84..0.92 of the RMS (spec README)
    ratio = reference["platform_l"] / exact["platform_l"]
    assert 0.8 < ratio.min() and ratio.max() < 0.97


def test_two_workers_are_bit_identical_to_serial(cluster, maps, reference):
    assert cluster.kind == "local" and cluster.n_workers == 2
    assert cluster.address.startswith("tcp://127.0.0.1:")          # loopback only
    assert map_chunks(_square, range(20), cluster) == [i * i for i in range(20)]
    for chunk_poses, blocks_per_part in ((None, None), (3, 1)):
        values = distributed_monte_carlo(maps, SAMPLES, SEED, executor=cluster, chunk_poses=chunk_poses,
                                         blocks_per_part=blocks_per_part)
        _same(values, reference)
    # a dask Client passed directly works too, and is not closed by the call
    _same(distributed_monte_carlo(maps, SAMPLES, SEED, executor=cluster.client), reference)
    assert cluster.client is not None


def test_joining_a_scheduler_does_not_shut_it_down(cluster, maps, reference):
    with get_executor(scheduler=cluster.address) as joined:
        assert joined.kind == "scheduler" and joined.n_workers == 2
        _same(distributed_monte_carlo(maps, SAMPLES, SEED, executor=joined, chunk_poses=6), reference)
    assert map_chunks(_square, [3], cluster) == [9]        # the cluster lives on
    with using_executor({"scheduler": cluster.address, "workers": None}) as ex:
        assert map_chunks(_square, [4], ex) == [16]


def test_resume_on_another_executor_gives_the_same_numbers(cluster, maps, reference, tmp_path, monkeypatch):
    import pkmerror.parallel as par

    original, calls = par._monte_carlo_part, {"n": 0}

    def dies_after_three(part):
        calls["n"] += 1
        if calls["n"] > 3:
            raise KeyboardInterrupt
        return original(part)

    monkeypatch.setattr(par, "_monte_carlo_part", dies_after_three)
    with pytest.raises(KeyboardInterrupt):
        distributed_monte_carlo(maps, SAMPLES, SEED, checkpoint=tmp_path, chunk_poses=4, blocks_per_part=1)
    monkeypatch.setattr(par, "_monte_carlo_part", original)
    assert len(list((tmp_path / "parts").glob("chunk-*.npz"))) == 3
    values = distributed_monte_carlo(maps, SAMPLES, SEED, executor=cluster, checkpoint=tmp_path, resume=True,
                                     chunk_poses=4, blocks_per_part=2)
    _same(values, reference)


def test_sweep_on_two_workers_equals_serial(cluster):
    kwargs = dict(params={"ra": [290.0, 310.0], "a": [120.0, 400.0]}, tolerance_scale=[1.0, 2.0],
                  workspace={"slices": 4, "rays": 16, "grid_step_deg": 12.0})
    serial = pe.sweep("2pru-1prs", **kwargs)
    distributed = pe.sweep("2pru-1prs", executor=cluster, **kwargs)
    assert serial.equals(distributed)
    assert int(distributed["valid"].sum()) == 2


def test_distributed_propagation_flags_bad_poses_and_matches_propagation(cluster, head, poses):
    # precondition, computed independently: the singular pose really is singular and reachable
    kin = head.inverse_kinematics(*SINGULAR_POSE)
    sv = np.linalg.svd(ErrorModel(head, 4).jacobian(kin), compute_uv=False)
    assert sv[-1] / sv[0] < 1e-12 and kin.discriminant.min() > 0
    # unreachable (limb 3 cannot span ra - rb cos(theta) > a), singular, beyond the joint limits
    bad = np.array([UNREACHABLE_POSE, SINGULAR_POSE, [poses[0, 0], 0.9, 0.0]])
    batch = np.vstack([poses[:5], bad[:1], poses[5:9], bad[1:], poses[9:12]])
    where_bad = np.array([5, 10, 11])
    ds = distributed_propagation(head, batch, 3000, 4, executor=cluster, chunk_poses=4)
    valid = ds["valid"].values
    assert valid.tolist() == [i not in where_bad[:2] for i in range(len(batch))]
    assert not ds["feasible"].values[where_bad].any()
    assert ds["reason"].values[5].startswith("unreachable")
    assert "singular" in ds["reason"].values[10]
    assert "passive joint limit" in ds["reason"].values[11]
    # NaN exactly where flagged; the valid poses get the numbers they get without the bad ones
    keep = np.flatnonzero(valid)
    ref = propagation_indices(head, batch[keep], method="montecarlo", samples=3000, seed=4)
    assert np.isinf(ds["condition"].values[~valid]).all()
    for name in ref.data_vars:
        if name in ("valid", "reason"):
            continue
        values = ds[name].values
        if name != "condition":
            assert np.isnan(values[~valid]).all(), name
        assert np.array_equal(values[keep], ref[name].values), name
    serial = distributed_propagation(head, batch, 3000, 4)
    for name in (n for n in ref.data_vars if n not in ("valid", "reason")):
        assert np.array_equal(serial[name].values, ds[name].values, equal_nan=True), name


def test_executor_context_closes_the_local_cluster():
    with get_executor(workers=1) as ex:
        assert isinstance(ex, Executor) and ex.n_workers == 1
        client = ex.client
    assert ex.client is None and client.status in ("closed", "closing")
