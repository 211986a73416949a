"""What differs on macOS and Windows, checked on Linux: case-insensitive output names, spawned
block workers' size threshold, long names, a stdout in a code page, helpers' semaphores at exit."""

from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path

import pytest

from icm3d_cli.errors import UsageError
from icm3d_cli.io.atomic import NAME_MAX, atomic_path, temporary_name
from icm3d_cli.pipeline import block_workers, segment_batch
from icm3d_cli.pipeline.segment_batch import NOT_RUN, Job, died_result, plan_jobs


def test_outputs_differing_only_in_case_collide_where_the_file_system_ignores_case(tmp_path, monkeypatch):
    for folder, name in (("a", "Scan.ply"), ("b", "scan.ply")):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / name).write_text("")
    inputs = [tmp_path / "a" / "Scan.ply", tmp_path / "b" / "scan.ply"]
    assert len(plan_jobs(inputs, tmp_path / "out")) == 2  # Linux: two files
    for platform in ("darwin", "win32"):
        monkeypatch.setattr(segment_batch.sys, "platform", platform)
        with pytest.raises(UsageError, match="would both write"):
            plan_jobs(inputs, tmp_path / "out")


def test_spawned_block_workers_wait_for_larger_files(tmp_path, monkeypatch):
    scan = tmp_path / "room.ply"
    scan.write_bytes(b"\0" * (3 << 20))  # 3 MB: the example room's size
    monkeypatch.setattr(block_workers, "usable_cores", lambda: 2)
    monkeypatch.setattr(block_workers.sys, "platform", "linux")
    assert block_workers.auto_count([scan], threads=1) == 1  # forked: ready at once
    assert block_workers.auto_count([scan], threads=2) == 0  # spawned: would start after the file is done
    monkeypatch.setattr(block_workers.sys, "platform", "darwin")
    assert block_workers.start_method(1) == "spawn" and block_workers.auto_count([scan], threads=1) == 0
    big = tmp_path / "big.ply"
    big.write_bytes(b"\0" * block_workers.AUTO_MIN_BYTES_SPAWNED)
    assert block_workers.auto_count([big], threads=1) == 1


def test_long_names_leave_room_for_the_temporary_file(tmp_path):
    target = tmp_path / ("b" * 240 + ".icm3d.json")  # 251 bytes: fits, its default temporary name would not
    assert len(temporary_name(target).encode()) <= NAME_MAX and temporary_name(target).endswith(".json")
    assert temporary_name(tmp_path / "x.ply").startswith(".x.")
    with atomic_path(target) as tmp:
        tmp.write_text("{}")
    assert target.read_text() == "{}"


def test_a_job_whose_output_name_is_too_long_is_not_done():
    name = Path("/tmp") / ("c" * 300 + ".icm3d.ply")
    job = Job(0, Path("/tmp/c.ply"), name, name.with_suffix(".json"), None)
    assert job.done() is False


def test_a_worker_that_died_in_a_ctrl_c_leaves_its_file_not_run():
    job = Job(0, Path("s.ply"), Path("s.icm3d.ply"), Path("s.icm3d.json"), None)
    assert died_result(job, RuntimeError("gone"), interrupted=True).status == NOT_RUN
    failed = died_result(job, RuntimeError("gone"), interrupted=False)
    assert failed.status == "failed" and "worker process died (gone)" in failed.error


def test_a_code_page_stdout_escapes_what_it_cannot_hold(monkeypatch):
    from icm3d_cli.cli.app import tolerant_stdout

    raw = io.BytesIO()
    monkeypatch.setattr(sys, "stdout", io.TextIOWrapper(raw, encoding="cp1252"))
    tolerant_stdout()
    print("部屋 1.ply Küche")
    sys.stdout.flush()
    assert raw.getvalue().decode("cp1252").strip() == "\\u90e8\\u5c4b 1.ply Küche"
    utf8 = io.TextIOWrapper(io.BytesIO(), encoding="utf-8")
    monkeypatch.setattr(sys, "stdout", utf8)
    tolerant_stdout()
    assert utf8.errors == "strict"  # a UTF-8 stdout holds everything: left alone


EXIT_WITH_QUEUES = r"""
import sys, types, multiprocessing as mp
sys.modules.setdefault("torch", types.ModuleType("torch"))  # the exit path taken once torch is loaded
queue, lock = mp.get_context("spawn").Queue(), mp.get_context("spawn").Lock()
from icm3d_cli.cli import app
app._exit(0)
"""


@pytest.mark.skipif(sys.platform == "win32", reason="named semaphores and their tracker are POSIX")
def test_the_fast_exit_gives_spawned_helpers_semaphores_back():
    done = subprocess.run([sys.executable, "-c", EXIT_WITH_QUEUES], capture_output=True, text=True, timeout=60,
                          env={"PYTHONPATH": ":".join(sys.path)})
    assert done.returncode == 0 and "leaked semaphore" not in done.stderr, done.stderr


def test_outputs_of_a_stopped_batch_count_only_when_written_since_it_began(tmp_path):
    import json
    import os
    import time

    from icm3d_cli.pipeline.segment_batch import _unreported

    job = Job(0, tmp_path / "s.ply", tmp_path / "s.icm3d.ply", tmp_path / "s.icm3d.json", None)
    assert _unreported(job, time.time()).status == NOT_RUN  # nothing there
    job.ply.write_bytes(b"ply")
    job.json.write_text(json.dumps({"num_points": 7, "num_instances": 2, "input_name": "s.ply"}))
    began = time.time() + 10  # the outputs are older than the batch: a previous run's
    assert _unreported(job, began).status == NOT_RUN
    for p in job.outputs():
        os.utime(p, (began + 1, began + 1))
    fresh = _unreported(job, began)
    assert fresh.status == "ok" and fresh.points == 7 and fresh.instances == 2
    job.ply.unlink()  # half of them: not done
    assert _unreported(job, began).status == NOT_RUN
