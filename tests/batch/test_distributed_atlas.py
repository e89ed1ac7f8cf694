"""One atlas over 2 gloo processes (torch.multiprocessing spawn, file store) against 1 process."""
import json

import numpy as np
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from meshes import sphere
from neuralatlas.atlas import atlas_config, fit_atlas, shape_from_arrays
from neuralatlas.atlas.distributed import fit_atlas_distributed, shard

STEPS = 12


def _shapes():
    V, F = sphere(2)
    return [shape_from_arrays(V=V, F=F, name="ball"),
            shape_from_arrays(V=V * np.array([1.4, 0.8, 1.0]), F=F, name="egg")]


def _config():
    return atlas_config("fast", "full", points=200, components=200, hidden=32, layers=3, latent_dim=8,
                        steps=STEPS, pool=5000)


def _worker(rank, world, store, out):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{store}", rank=rank, world_size=world)
    try:
        atlas = fit_atlas_distributed(_shapes(), _config(), seed=3, log_every=1)
        if rank == 0:
            atlas.save(f"{out}.npz")
            with open(f"{out}.json", "w") as f:
                json.dump({"history": atlas.history, "train": atlas.train}, f)
    finally:
        dist.destroy_process_group()
        torch.set_num_threads(threads)


def _run(world, tmp_path):
    """Rank 0 in this process, ranks 1… spawned (each child pays a Python + torch start)."""
    out, store = tmp_path / f"w{world}", str(tmp_path / f"store{world}")
    ctx = mp.get_context("spawn")
    children = [ctx.Process(target=_worker, args=(r, world, store, str(out))) for r in range(1, world)]
    for c in children:
        c.start()
    try:
        _worker(0, world, store, str(out))
    finally:
        for c in children:
            c.join(120)
    assert all(c.exitcode == 0 for c in children)
    return json.loads(out.with_suffix(".json").read_text()), out.with_suffix(".npz")


def test_two_processes_follow_the_one_process_trajectory(tmp_path):
    from neuralatlas.atlas.result import SurfaceAtlas

    one, f1 = _run(1, tmp_path)
    two, f2 = _run(2, tmp_path)
    l1 = np.array([h["loss"] for h in one["history"]])
    l2 = np.array([h["loss"] for h in two["history"]])
    assert len(l1) == len(l2) == STEPS and np.all(np.isfinite(l1))
    assert l1[-1] < l1[0]  # it trains
    # Same draws per shape, same initialisation: only the order of float32 sums differs (one autograd graph
    # over both shapes vs. two graphs and an all-reduce), ~1e-7 relative per step; Adam's normalised steps
    # carry that over 12 steps far below 1e-4 (measured ≈1e-6), while different draws (another seed) move
    # the loss by ≈1e-2 relative.
    np.testing.assert_allclose(l2, l1, rtol=1e-4)
    assert two["train"]["distributed"] == {"world_size": 2, "backend": "gloo", "shards": [[0], [1]]}
    a1, a2 = SurfaceAtlas.load(f1), SurfaceAtlas.load(f2)
    s1, s2 = a1.model.state_dict(), a2.model.state_dict()
    assert s1.keys() == s2.keys()
    for k in s1:  # codes gathered from their ranks; shared networks identical on every rank
        torch.testing.assert_close(s2[k], s1[k], rtol=1e-3, atol=1e-5)
    # the same form as a single-process atlas
    ref = fit_atlas(_shapes(), _config(), seed=3)
    assert ref.model.state_dict().keys() == s1.keys() and a2.n_shapes == ref.n_shapes == 2
    assert set(ref.train) <= set(a2.train)


def test_shard_is_a_partition():
    for n, w in [(5, 2), (2, 2), (7, 3)]:
        parts = [shard(n, w, r) for r in range(w)]
        assert sorted(sum(parts, [])) == list(range(n)) and all(parts)


def test_cli_distributed_without_torchrun_is_one_line(tmp_path, monkeypatch, capsys):
    from meshes import write_obj
    from neuralatlas.cli.main import main

    for k in ("RANK", "WORLD_SIZE"):
        monkeypatch.delenv(k, raising=False)
    write_obj(tmp_path / "ball.obj", *sphere(1))
    assert main(["atlas", str(tmp_path / "ball.obj"), "-o", str(tmp_path / "a.npz"), "--distributed",
                 "--steps", "1"]) == 2
    assert capsys.readouterr().err.strip() == ("neuralatlas: error: --distributed needs a torchrun launch: "
                                               "torchrun --nproc-per-node N $(which neuralatlas) atlas … "
                                               "--distributed")
    assert not (tmp_path / "a.npz").exists()
