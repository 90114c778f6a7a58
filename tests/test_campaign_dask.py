"""The Dask executor: the same campaign spread over a local cluster of 2 worker processes (pinned to the CPU in CI)
gives the same rows and results as the in-process executor, every batch is stored once, a worker killed mid-batch
loses and repeats no row, and progress per worker is kept in the store. The GPU pinning (one worker per GPU,
``CUDA_VISIBLE_DEVICES``) is checked as far as a CPU allows: the plan of workers and each one's device."""

from __future__ import annotations

import pytest

from test_campaign_batches import drop_campaign
from warpdem.calibration import campaign as cp
from warpdem.calibration.executors import (DEVICE_ENV, LocalExecutor, batch_cost, batch_device, gpu_selection,
                                          make_executor, visible_gpus, worker_device, worker_plan)
from warpdem.calibration.store import CampaignStore
from warpdem.errors import ParameterError

pytest.importorskip("distributed")


def test_dask_local_cluster_two_workers_equals_in_process(tmp_path):
    from warpdem.calibration.executors import DaskExecutor

    c = drop_campaign(batch_size=6)  # 17 tasks -> 3 batches over 2 workers
    local = cp.run_campaign(c, tmp_path / "local.sqlite", LocalExecutor())
    stored = []
    with DaskExecutor(workers=2) as ex:
        dask = cp.run_campaign(c, tmp_path / "dask.sqlite", ex, on_batch=lambda r: stored.append(len(r)))
        assert len(ex._client.scheduler_info()["workers"]) == 2
        # a passed wall-time deadline: the two batches in flight checkpoint on their workers, none other starts
        with pytest.raises(cp.CampaignInterrupted) as stop:
            cp.run_campaign(c, tmp_path / "cut.sqlite", ex, deadline=0.0)
        assert (stop.value.done, stop.value.checkpointed) == (0, 2)
    resumed = cp.run_campaign(c, tmp_path / "cut.sqlite")  # in this process, from the workers' checkpoints
    assert [r.responses for r in resumed.rows] == [r.responses for r in local.rows]
    assert sum(r.provenance["resumed_at_s"] > 0 for r in resumed.rows) == 12
    assert sorted(stored) == [5, 6, 6]
    assert dask.complete and len(dask.rows) == 17
    batch_sizes = {r.provenance["batch_worlds"] for r in dask.rows}
    assert batch_sizes == {5, 6}
    for a, b in zip(local.rows, dask.rows):
        assert (a.row, a.seed, a.params) == (b.row, b.seed, b.params)
        assert a.responses == pytest.approx(b.responses, rel=1e-6, abs=1e-9)


def test_worker_device_pins_one_gpu_per_worker(monkeypatch):
    # --gpus N|all over the visible GPUs (their driver ids, CUDA_VISIBLE_DEVICES respected)
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "2,3")
    assert visible_gpus(2) == ["2", "3"] and visible_gpus(0) == []
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES")
    assert visible_gpus(4) == ["0", "1", "2", "3"]
    assert gpu_selection("all", ["0", "1"]) == ["0", "1"] and gpu_selection("1", ["0", "1"]) == ["0"]
    with pytest.raises(ParameterError, match=r"--gpus = '3' is invalid: accepted all or a count from 1 to 2"):
        gpu_selection("3", ["0", "1"])
    with pytest.raises(ParameterError, match="none is here; --workers N starts N CPU workers"):
        gpu_selection("all", [])
    # one worker per GPU, each seeing only its own (as cuda:0), named in this process's numbering
    plan = worker_plan(["2", "3"])
    assert list(plan) == ["cuda:0", "cuda:1"]
    assert [(e["CUDA_VISIBLE_DEVICES"], e[DEVICE_ENV]) for e in plan.values()] == [("2", "cuda:0"), ("3", "cuda:0")]
    assert {k: e[DEVICE_ENV] for k, e in worker_plan(None, 2).items()} == {"cpu-0": "cpu", "cpu-1": "cpu"}
    # the device each batch runs on: the pinned one; a CPU campaign stays on the CPU
    assert batch_device(None, "cuda:0", "cuda:1", 0) == "cuda:0"
    assert batch_device("cuda:1", "cuda:0", "cuda:1", 0) == "cuda:0"
    assert batch_device("cpu", "cuda:0", "cuda:1", 0) == "cpu"
    # workers of another cluster (--scheduler) pin nothing: by worker number modulo the GPUs
    assert worker_device(None, 0, 0) is None  # no GPU: the campaign's device
    assert worker_device("cpu", 3, 4) == "cpu"  # CPU asked: stays on CPU
    assert [worker_device(None, w, 2) for w in range(4)] == ["cuda:0", "cuda:1", "cuda:0", "cuda:1"]
    assert worker_device("cuda", 5, 4) == "cuda:1"
    assert batch_device(None, None, "tcp://10.0.0.1:4000", 1) == "cuda:0"


def test_batches_go_out_costliest_first():
    """Cost = worlds x particles x simulated time / dt: the drop rig's worlds are one sphere each, so a batch
    costs its world count times its longest world's steps (a higher drop falls longer)."""
    c = drop_campaign(design={"kind": "table", "rows": [[10.0, 0.5, 0.1]] * 3})
    spec, tasks = c.spec(), c.tasks()
    high = [cp.Task(t.row, t.seed, 0, {**t.params, "drop_height_mm": 20.0}) for t in tasks]
    one, three, tall = batch_cost(spec, tasks[:1]), batch_cost(spec, tasks), batch_cost(spec, high[:1])
    assert three == pytest.approx(3 * one) and tall > one


def test_executor_choice_errors():
    with pytest.raises(ParameterError, match="--executor"):
        make_executor("ray")
    with pytest.raises(ParameterError, match="only with --executor dask"):
        make_executor("local", scheduler="tcp://127.0.0.1:8786")
    with pytest.raises(ParameterError, match="--gpus = '2' is invalid: accepted only with --executor dask"):
        make_executor("local", gpus="2")
    with pytest.raises(ParameterError, match="no value with --scheduler"):
        make_executor("dask", scheduler="tcp://127.0.0.1:8786", gpus="all")
    with pytest.raises(ParameterError, match="--workers = 0 is invalid"):
        make_executor("dask", workers=0)


def test_worker_killed_mid_batch_loses_and_repeats_no_row(tmp_path):
    """SIGKILL one of two workers while both run a batch: the scheduler gives the batch to a worker again, every
    (row, seed) is stored exactly once, with the in-process results, and each worker's progress is stored."""
    import os
    import signal
    import threading
    import time

    from warpdem.calibration.executors import DaskExecutor

    c = drop_campaign()  # no batch size: the 17 rows are shared by the 2 workers as batches of 9 and 8
    local = cp.run_campaign(c, tmp_path / "local.sqlite", LocalExecutor())
    stored, killed = [], {}
    with DaskExecutor(workers=2) as ex:
        client = ex._connect()

        def kill_one_mid_batch():
            deadline = time.time() + 120
            while time.time() < deadline:
                busy = [w for w, keys in client.processing().items() if keys]
                if len(busy) == 2:
                    pids = client.run(os.getpid)
                    killed.update(worker=busy[0], stored_before=len(stored))
                    os.kill(pids[busy[0]], signal.SIGKILL)
                    return
                time.sleep(0.05)

        killer = threading.Thread(target=kill_one_mid_batch)
        killer.start()
        dask = cp.run_campaign(c, tmp_path / "dask.sqlite", ex, on_batch=lambda r: stored.append(len(r)))
        killer.join()
    assert killed and killed["stored_before"] == 0, "killed while both batches were running"
    assert sorted(stored) == [8, 9], "each batch stored once"
    assert dask.complete and [(r.row, r.seed) for r in dask.rows] == [(i, i) for i in range(17)]
    for a, b in zip(local.rows, dask.rows):
        assert a.responses == pytest.approx(b.responses, rel=1e-6, abs=1e-9)
    with CampaignStore(tmp_path / "dask.sqlite") as st:
        progress = st.values("drop-bbd", "progress.")
    assert set(progress) <= {"progress.cpu-0", "progress.cpu-1"}
    assert sum(p["batches_done"] for p in progress.values()) == 2
    assert sum(p["worlds_done"] for p in progress.values()) == 17
    assert all(p["device"] == "cpu" and p["sphere_steps_per_s"] > 0 for p in progress.values())


def test_scheduler_address_joins_an_existing_cluster(tmp_path):
    """--scheduler ADDR: the batches run on the workers of a cluster started elsewhere (here one CPU worker
    process), named in the progress by Dask's name for them."""
    from distributed import LocalCluster

    from warpdem.calibration.executors import DaskExecutor

    c = drop_campaign(design={"kind": "table", "rows": [[10.0, 0.5, 0.1], [12.0, 0.5, 0.1]]}, batch_size=1)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with DaskExecutor(scheduler=cluster.scheduler_address) as ex:
            assert ex.worker_count() == 1
            result = cp.run_campaign(c, tmp_path / "s.sqlite", ex)
        worker = next(iter(cluster.workers.values())).name
    assert result.complete and {r.provenance["worker"] for r in result.rows} == {str(worker)}
    with CampaignStore(tmp_path / "s.sqlite") as st:
        assert st.value("drop-bbd", f"progress.{worker}")["batches_done"] == 2
