"""The CLI's malloc setting: freed multi-MB blocks are reused instead of page-faulted in again."""

from __future__ import annotations

import subprocess
import sys

import pytest

# the shape of a set-abstraction level: linear layers over (centres x neighbours, C) rows, whose
# 4-16 MB outputs are allocated and freed on every forward
PROBE = """
import resource, sys
import torch
torch.set_num_threads(1)
if sys.argv[1] == "tuned":
    from icm3d_cli.allocator import keep_freed_memory
    assert keep_freed_memory()
w1, w2, w3 = torch.randn(64, 32), torch.randn(128, 64), torch.randn(32, 128)
def forward():
    x = torch.randn(32768, 32)
    for _ in range(3):
        h = torch.nn.functional.linear(x, w1).relu_()
        h = torch.nn.functional.linear(h, w2).relu_()
        x = torch.nn.functional.linear(h, w3)
    return x.amax()
for _ in range(10):  # the heap settles (its layout grows a little over the first forwards)
    forward()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    forward()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True)
    return int(out.stdout.strip())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt (Linux)")
def test_freed_memory_is_reused_without_page_faults():
    # With glibc's defaults these 20 forwards usually fault about 180,000 pages (its adaptive mmap
    # threshold sometimes avoids it, so that side is not asserted); kept memory faults almost none.
    assert faults("tuned") < 4000


LARGE_PROBE = """
import resource, sys
import numpy as np
if sys.argv[1] == "tuned":
    from icm3d_cli.allocator import keep_freed_memory
    assert keep_freed_memory()
x = np.ones((2_000_000, 3))
def step():
    return ((x - 1.0) / 0.04).astype(np.int64).sum()  # 48 MB temporaries, above any mmap threshold
step()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    step()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt (Linux)")
def test_freed_whole_scan_arrays_are_reused_too():
    # glibc maps blocks above 32 MB afresh every time (thousands of faults per step); the heap
    # keeps them once mmap is off
    run = lambda mode: int(subprocess.run([sys.executable, "-c", LARGE_PROBE, mode], capture_output=True,  # noqa: E731
                                          text=True, check=True).stdout.strip())
    assert run("tuned") < 200 < run("glibc")
