"""Ctrl-C on `neuralatlas batch` (the Ray runtime it starts itself): exit 130, the finished rows kept, nothing left.

Its own module, outside the module-scoped Ray cluster of ``test_ray_batch.py``: the command starts a
local cluster of its own in a child process.
"""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip("ray", reason="ray is not installed (pip install 'neuralatlas[distributed]')")

from meshes import grid_disk, write_obj  # noqa: E402


def _rows(path):
    return {r["id"]: r for r in map(json.loads, open(path))}


def test_ctrl_c_exits_130_and_keeps_what_finished(tmp_path):
    """The resumed run after an interrupt is test_ray_batch's; here the command's own runtime shuts down."""
    m = tmp_path / "meshes"
    m.mkdir()
    write_obj(m / "d6.obj", *grid_disk(6))
    write_obj(m / "d7.obj", *grid_disk(7))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "neuralatlas", "batch", str(m), "-o", str(out), "--steps", "100000",
           "--num-cpus", "2"]
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    t0 = time.time()
    # Started as an interactive shell starts a command: SIGINT at its default. An ignored SIGINT is inherited
    # through exec, and a Python started with it ignored never raises KeyboardInterrupt: that is how pytest
    # itself runs when a non-interactive shell starts `make test` in the background (`make test &` in a script).
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.time() + 240
        while time.time() < deadline and not list((out / "results" / "fit").glob("*/started.json")):
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.2)
        assert list((out / "results" / "fit").glob("*/started.json")), "no fit started within 240 s"
        t1 = time.time()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
        print(f"fit started after {t1 - t0:.1f} s, the command ended {time.time() - t1:.1f} s after Ctrl-C")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "interrupted" in err.splitlines()[-1] and "Check failed" not in err
    table = _rows(out / "results.jsonl")
    assert len(table) == 4  # one row per job, written after the interrupt
    assert {r["status"] for r in table.values()} == {"ok", "interrupted"}
    for r in table.values():  # an ok row is on disk (a job can also finish there after the driver stopped listening)
        assert r["status"] != "ok" or (out / "results" / r["kind"] / r["key"][:16] / "row.json").is_file()
    assert {table[f"fit:{n}"]["status"] for n in ("d6", "d7")} == {"interrupted"}  # 100k steps: none done
    assert not (out / ".stop").exists()
    assert "interrupted" in (out / "summary.html").read_text()
