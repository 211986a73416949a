"""Block workers (``segment --block-workers``): helper processes that share a scan's blocks must
leave every output as it is without them, whatever order their results come in, and a helper
that fails or holds another model must only cost time."""

from __future__ import annotations

import os
import time
from concurrent.futures import Future

import numpy as np
import pytest

from icm3d_cli.pipeline.block_workers import BlockWorkers, auto_count, ordered_batches, usable_cores
from icm3d_cli.pipeline.segment import SegmentOptions, segment_scan
from icm3d_cli.pipeline import windows
from icm3d_cli.pipeline.windows import num_batches, process_batch, window_arrays
from tests.pipeline.test_segment_models import box_room, model_folder  # noqa: F401 (fixture)

pytestmark = pytest.mark.usefixtures("one_thread")


class _LateFuture(Future):
    """Done only once asked for its result: the main process must work ahead meanwhile."""

    def __init__(self, compute) -> None:
        super().__init__()
        self._compute = compute

    def done(self) -> bool:
        return False

    def result(self, timeout=None):
        return self._compute()


class FakeWorkers:
    """In-process stand-in for :class:`BlockWorkers`: ``capacity`` batches handed out at a time,
    answered late (``late``) or at once."""

    def __init__(self, model, capacity: int, late: bool, fail: frozenset[int] = frozenset()) -> None:
        self.model, self._capacity, self.late, self.fail, self.broken = model, capacity, late, fail, None
        self.handed: list[int] = []

    def capacity(self, model) -> int:
        return self._capacity

    def submit(self, arrays, settings) -> Future:
        self.handed.append(arrays.start)

        def compute():
            if arrays.start in self.fail:
                raise ValueError("this batch fails in the helper")
            timings: dict[str, float] = {}
            return process_batch(self.model, arrays, settings, timings), timings

        if self.late:
            return _LateFuture(compute)
        future: Future = Future()
        try:
            future.set_result(compute())
        except ValueError as e:
            future.set_exception(e)
        return future


def _same(a, b) -> bool:
    return bool((a.instance == b.instance).all() and (a.semantic == b.semantic).all() and (a.score == b.score).all())


@pytest.fixture(scope="module")
def shipped():
    from icm3d_cli.pipeline.models import open_model

    return open_model("indoor-synthetic")


_ALONE: dict = {}


@pytest.mark.parametrize("pad,late,ahead,fail", [(False, False, 64, ()), (False, True, 64, ()), (False, True, 1, ()),
                                                 (False, False, 64, (2, 5)), (True, True, 64, ())])
def test_ordered_batches_come_in_tiling_order_whoever_computes_them(shipped, pad, late, ahead, fail, monkeypatch):
    """Helpers answering at once or late, the main process allowed to work one batch ahead or
    many, batches failing in the helper (done in the main process instead): same results."""
    from icm3d_cli.data.blocks import tile
    from icm3d_cli.model.decode import DecodeSettings
    from icm3d_cli.pipeline import block_workers

    monkeypatch.setattr(block_workers, "MAX_AHEAD", ahead)
    scan, _, _ = box_room(seed=7, room=(2.5, 2.0), encode=False)
    tiling = tile(scan, shipped.blocks)
    settings = DecodeSettings.from_config(shipped.config)
    n = num_batches(tiling, 2, pad)
    assert n >= 6
    if pad not in _ALONE:
        _ALONE[pad] = [(a.start, r) for a, r in ordered_batches(tiling, shipped, settings, 2, pad, {})]
    alone = _ALONE[pad]
    size = 2 if pad else 1
    fake = FakeWorkers(shipped, capacity=2, late=late, fail=frozenset(size * k for k in fail))
    timings: dict[str, float] = {}
    shared = [(a.start, r) for a, r in ordered_batches(tiling, shipped, settings, 2, pad, timings, fake)]
    assert [s for s, _ in shared] == [window_arrays(tiling, k, 2, pad).start for k in range(n)]
    assert [s for s, _ in shared] == [s for s, _ in alone]
    for (_, a), (_, b) in zip(alone, shared):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            assert np.array_equal(x.semantic, y.semantic)
            assert [(list(i.points), i.class_id, i.score) for i in x.instances] == \
                   [(list(i.points), i.class_id, i.score) for i in y.instances]
    if late:  # the main process works ahead while the helpers' batches are not done
        assert 0 < len(fake.handed) < n
    else:  # helpers that answer at once get every batch but the first, which the main process takes
        assert len(fake.handed) == n - 1 and window_arrays(tiling, 0, 2, pad).start not in fake.handed
    answered = [s for s in fake.handed if s not in fake.fail]
    assert timings["helper_samples"] == sum(min(s + size, len(tiling)) - s for s in answered)
    assert fake.broken is None  # a batch failing in a helper does not retire the helpers


@pytest.mark.parametrize("pad", [False, True])
def test_decoding_by_votes_skips_the_cube_search_and_changes_no_window(shipped, pad, monkeypatch):
    """The default model decodes by votes, which read no cube scores: a batch's neighbourhoods
    leave the cube kNN out, and its windows are those of the full inputs. By score they keep it."""
    from dataclasses import replace

    from icm3d_cli.data.blocks import tile
    from icm3d_cli.model.decode import DecodeSettings

    asked: list[bool] = []
    full_inputs = windows.network_inputs

    def spy(arrays, config, cubes=True):
        asked.append(cubes)
        return full_inputs(arrays, config, cubes)

    monkeypatch.setattr(windows, "network_inputs", spy)
    scan, _, _ = box_room(seed=7, room=(2.5, 2.0), encode=False)
    tiling = tile(scan, shipped.blocks)
    votes = DecodeSettings.from_config(shipped.config)
    assert votes.candidates == "votes"
    found = 0
    for k in range(3):
        arrays = window_arrays(tiling, k, 2, pad)
        lean = process_batch(shipped, arrays, votes, {})
        full = windows.predict_windows(shipped, full_inputs(arrays, shipped.config), votes, {})
        for x, y in zip(lean, full, strict=True):
            np.testing.assert_array_equal(x.semantic, y.semantic)
            assert [(i.points.tolist(), i.class_id, i.score) for i in x.instances] == \
                   [(i.points.tolist(), i.class_id, i.score) for i in y.instances]
            found += len(x.instances)
    assert asked == [False] * 3 and found > 0
    process_batch(shipped, window_arrays(tiling, 0, 2, pad), replace(votes, candidates="score"), {})
    assert asked[-1] is True


@pytest.mark.parametrize("start", ["spawn", "fork"])
def test_block_workers_give_the_same_labels_and_survive_a_dead_helper(start):
    from icm3d_cli.pipeline.models import open_model

    shipped = open_model("indoor-synthetic")  # forking is only safe before any work in this process
    with BlockWorkers(shipped, 1, start=start) as helpers:
        scan, _, _ = box_room(seed=8, room=(4.0, 3.0), encode=False)
        alone, t_alone = segment_scan(scan, shipped, SegmentOptions())
        deadline = time.monotonic() + 120
        while not helpers.capacity(shipped):  # started, holding the same model
            assert time.monotonic() < deadline, "the block worker did not start"
            time.sleep(0.05)
        shared, timings = segment_scan(scan, shipped, SegmentOptions(), workers=helpers)
        assert _same(alone, shared) and len(alone.instances) > 0
        assert 0 < timings["helper_samples"] <= timings["blocks"] == t_alone["blocks"]
        for process in list(helpers._pool._processes.values()):  # noqa: SLF001 - kill it from outside
            process.kill()
            process.join()
        again, timings = segment_scan(scan, shipped, SegmentOptions(), workers=helpers)
        assert _same(alone, again)
        assert helpers.broken and "failed" in helpers.broken
        assert helpers.capacity(shipped) == 0


def test_helpers_holding_another_model_are_not_used(shipped):
    workers = BlockWorkers.__new__(BlockWorkers)  # no processes: only the start-up answer matters
    for held in (("not-the-same-sha256", shipped.precision), (shipped.sha256, "bf16")):
        started: Future = Future()
        started.set_result(held)
        workers._started, workers.broken, workers.count = [started], None, 1
        assert workers.capacity(shipped) == 0 and "another model" in workers.broken
    started = Future()
    started.set_result((shipped.sha256, shipped.precision))
    workers._started, workers.broken = [started], None
    assert workers.capacity(shipped) == 2
    failed: Future = Future()
    failed.set_exception(RuntimeError("no such folder"))
    workers._started, workers.broken = [failed], None
    assert workers.capacity(shipped) == 0 and "no such folder" in workers.broken


def test_the_default_count_needs_a_large_file_spare_cores_and_one_file_at_a_time(tmp_path):
    small, large = tmp_path / "small.ply", tmp_path / "large.ply"
    small.write_bytes(b"x" * 1000)
    with open(large, "wb") as f:
        f.truncate(9 << 20)
    assert auto_count([small]) == 0
    assert auto_count([small, large]) == (1 if usable_cores() >= 2 else 0)
    assert auto_count([large], file_workers=2) == 0
    assert auto_count([large], device="cuda") == 0
    assert auto_count([tmp_path / "missing.ply"]) == 0
    assert os.path.getsize(large) == 9 << 20


def test_block_workers_are_checked(shipped):
    from dataclasses import replace

    import torch

    with pytest.raises(ValueError, match="at least one"):
        BlockWorkers(shipped, 0)
    with pytest.raises(ValueError, match="spawn or fork"):
        BlockWorkers(shipped, 1, start="thread")
    with pytest.raises(ValueError, match="CPU"):
        BlockWorkers(replace(shipped, device=torch.device("cuda")), 1)


def test_a_helper_that_stops_answering_costs_only_one_timeout(monkeypatch):
    import signal

    from icm3d_cli.pipeline import block_workers
    from icm3d_cli.pipeline.models import open_model

    shipped = open_model("indoor-synthetic")
    helpers = BlockWorkers(shipped, 1, start="fork")
    try:
        while not helpers.capacity(shipped):
            time.sleep(0.05)
        for process in helpers._pool._processes.values():  # noqa: SLF001
            os.kill(process.pid, signal.SIGSTOP)
        monkeypatch.setattr(block_workers, "HELPER_TIMEOUT", 4.0)
        scan, _, _ = box_room(seed=9, encode=False)
        t0 = time.monotonic()
        alone, _ = segment_scan(scan, shipped, SegmentOptions())
        t1 = time.monotonic()
        shared, _ = segment_scan(scan, shipped, SegmentOptions(), workers=helpers)
        t2 = time.monotonic()
        assert _same(alone, shared)
        assert helpers.broken and "Timeout" in helpers.broken
        # it held two batches: the second is done here at once, not after a second timeout
        assert t2 - t1 < (t1 - t0) + 4.0 + 3.0
    finally:
        t0 = time.monotonic()
        helpers.close()
        assert time.monotonic() - t0 < 5  # the stopped helper is killed, not waited for


@pytest.mark.skipif(not os.sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_helpers_die_with_a_killed_main_process(tmp_path):
    """A main process killed outright (no close()) leaves no helper behind."""
    import signal
    import subprocess
    import sys

    code = (
        "import os, sys, time, torch\n"
        "torch.set_num_threads(1)\n"
        "from icm3d_cli.pipeline.models import open_model\n"
        "from icm3d_cli.pipeline.block_workers import BlockWorkers\n"
        "m = open_model('indoor-synthetic')\n"
        "w = BlockWorkers(m, 1, start='fork')\n"
        "while not w.capacity(m): time.sleep(0.05)\n"
        "print(*[p.pid for p in w._pool._processes.values()], flush=True)\n"
        "time.sleep(60)\n"
    )
    main = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(p) for p in main.stdout.readline().split()]
        assert pids
    finally:
        main.send_signal(signal.SIGKILL)
        main.wait()
    deadline = time.monotonic() + 10
    alive = pids
    while alive and time.monotonic() < deadline:
        time.sleep(0.1)
        alive = [p for p in pids if _running(p)]
    assert not alive


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"  # a zombie has exited
    except OSError:
        return False
