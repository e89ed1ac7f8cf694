"""Bit-reproducible ``steps=`` runs of ``implicit`` (and ``prune``): twice on the CPU, every saved array equal."""

from _fixtures import tiny_config, write_two_chart_obj


def _saved(surf, path):
    from neuralatlas.io.npzfile import read_npz

    return read_npz(surf.save(path))[0]


def test_implicit_steps_runs_are_bit_identical(tmp_path):
    from neuralatlas.implicit import PruneConfig, fit_implicit, prune_implicit

    obj = write_two_chart_obj(tmp_path / "ball.obj")
    cfg = tiny_config(steps=15, sdf_points=2000, uv_points=2000, eval_points=500, mc_resolution=16)
    runs = [fit_implicit(obj, cfg, seed=4) for _ in range(2)]
    a, b = (_saved(r, tmp_path / f"r{i}.npz") for i, r in enumerate(runs))
    assert a.keys() == b.keys() and any(k.startswith("net.uv.") for k in a)
    differ = [k for k in a if a[k].tobytes() != b[k].tobytes()]
    assert not differ, differ
    for m in ("chart_accuracy", "uv_mae", "sdf_surface_error_rel", "chamfer_rel"):
        assert runs[0].metrics[m] == runs[1].metrics[m], m
    # a different seed does change the networks (the test can fail)
    c = _saved(fit_implicit(obj, cfg, seed=5), tmp_path / "c.npz")
    assert any(a[k].tobytes() != c[k].tobytes() for k in a if k.startswith("net."))
    pruned = [prune_implicit(runs[0], PruneConfig(amount=0.5, rounds=1, steps=3), mesh=str(obj), seed=1)[0]
              for _ in range(2)]
    p, q = (_saved(r, tmp_path / f"p{i}.npz") for i, r in enumerate(pruned))
    assert all(p[k].tobytes() == q[k].tobytes() for k in p)
