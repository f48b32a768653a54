"""numpy's OpenBLAS workers sleep once a product ends (``app/__init__.py``): by OpenBLAS's
default they spin ~0.1 s after every product, on the cores the next stage of an answer
needs. Measured in a fresh process, as the setting is read when numpy loads."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import json, os, sys, time
import app  # before numpy, as `python -m app` imports it
import numpy as np
a = np.ones((1500, 1500))
a @ a
def ticks():
    me = str(os.getpid())
    out = {}
    for t in os.listdir(f"/proc/{me}/task"):
        if t != me:
            with open(f"/proc/{me}/task/{t}/stat") as f:
                out[t] = int(f.read().rsplit(")", 1)[1].split()[11])  # utime
    return out
spun = 0
for _ in range(3):
    a @ a
    before = ticks()
    time.sleep(0.3)
    after = ticks()
    spun += sum(v - before.get(t, 0) for t, v in after.items())
print(json.dumps({"timeout": os.environ.get("OPENBLAS_THREAD_TIMEOUT"), "ticks": spun,
                  "hz": os.sysconf("SC_CLK_TCK")}))
"""


def _probe(env: dict[str, str]) -> dict[str, float]:
    out = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, env=env, check=True,
                         capture_output=True, text=True, timeout=120).stdout  # fmt: skip
    return json.loads(out)


def test_numpys_blas_workers_do_not_spin_after_a_product() -> None:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_THREAD_TIMEOUT"}
    env["PYTHONPATH"] = str(ROOT)
    asleep = _probe(env)
    assert asleep["timeout"] == "4"
    # the other threads' CPU in the 0.3 s after each of three products: none to speak of
    assert asleep["ticks"] / asleep["hz"] <= 0.03, asleep
    if (os.cpu_count() or 1) >= 2:  # with one core OpenBLAS starts no workers to compare
        spinning = _probe({**env, "OPENBLAS_THREAD_TIMEOUT": "28"})  # OpenBLAS's default
        assert spinning["ticks"] / spinning["hz"] >= 0.1, spinning
