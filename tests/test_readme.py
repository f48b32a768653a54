"""The README's tour, run as written: its shell blocks marked ``<!-- tour -->``, in order, in an
empty folder, against a real server on a free loopback port (the only change to the text:
``http://127.0.0.1:8000`` becomes that port). Every curl request must succeed (an HTTP error
fails the tour), and the answers must say what the tour says they do."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.api.conftest import free_port

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
STAND_IN = Path(__file__).resolve().parent / "curl_stand_in.py"
TOUR = re.compile(r"<!-- tour -->\n```sh\n(.*?)```", re.S)
URL = "http://127.0.0.1:8000"
TIMEOUT_S = 240  # the tour takes about a minute on two loaded cores

# Before the tour: stop at the first failing command, make every curl fail on an HTTP error
# (its body still printed) and end each answer with a newline, and stop the server the tour
# started if the tour ends early.
PRELUDE = """set -euo pipefail
trap 'kill $(jobs -p) 2>/dev/null || true' EXIT
curl() { %s -sS --fail-with-body -w '\\n' "$@"; }
"""


def tour_blocks(text: str) -> list[str]:
    return TOUR.findall(text)


def test_the_tour_is_marked_in_order() -> None:
    blocks = tour_blocks(README.read_text())
    joined = "\n".join(blocks)
    # the steps the tour promises, in the order it promises them
    steps = ["map build", "app serve", "/localize", "session=", "/admin/references", "kill %1"]
    at = [joined.find(s) for s in steps]
    assert -1 not in at, dict(zip(steps, at, strict=True))
    assert at == sorted(at)
    assert all(URL in b for b in blocks[1:4])


def answers(stdout: str) -> list[dict[str, Any]]:
    """Every JSON object printed on a line of its own (curl's answers)."""
    out = []
    for line in stdout.splitlines():
        if line.startswith("{"):
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                pass
    return out


def run_tour(workdir: Path, use_curl: bool) -> tuple[int, str, str]:
    port = free_port()
    bin_dir = workdir / ".bin"
    bin_dir.mkdir()
    (bin_dir / "python").symlink_to(sys.executable)  # `python` is this interpreter
    curl = "command curl" if use_curl else f"{sys.executable} {STAND_IN}"
    script = PRELUDE % curl + "\n".join(tour_blocks(README.read_text()))
    script = script.replace(URL, f"http://127.0.0.1:{port}")
    env = {
        **{k: v for k, v in os.environ.items() if not k.startswith("VPR_")},
        "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}",
        "PYTHONPATH": str(ROOT),
        "VPR_PORT": str(port),
    }
    out, err = workdir / ".stdout", workdir / ".stderr"
    with out.open("w") as o, err.open("w") as e:
        # files, not pipes: the server's worker processes outlive the tour's last line
        proc = subprocess.Popen(
            ["bash", "-c", script], cwd=workdir, env=env, stdout=o, stderr=e,
            start_new_session=True,
        )  # fmt: skip
    try:
        proc.wait(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the tour took over {TIMEOUT_S} s:\n{err.read_text()[-3000:]}")
    finally:
        try:  # the tour's own process group: bash, its server and the server's workers
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()
    stdout, stderr = out.read_text(), err.read_text()
    return proc.returncode, stdout, stderr


@pytest.mark.skipif(shutil.which("bash") is None, reason="the tour's blocks are bash")
def test_the_tour_runs_as_written(tmp_path: Path) -> None:
    rc, stdout, stderr = run_tour(tmp_path, use_curl=shutil.which("curl") is not None)
    assert rc == 0, f"the tour failed (exit {rc}):\n{stdout[-3000:]}\n{stderr[-4000:]}"
    assert (tmp_path / "photos" / "poses.csv").read_text().startswith("name,label,x,y,z\n")
    got = answers(stdout)
    localized = [a for a in got if "matches" in a]
    # photo 0002 lies between references 0001 and 0003; the raw body 0004 between 0003 and 0005
    assert localized[0]["localized"] is True
    assert localized[0]["matches"][0]["name"] in {"0001.png", "0003.png"}
    assert localized[0]["pose"] is None and localized[0]["pose_reason"]
    assert localized[1]["matches"][0]["name"] in {"0003.png", "0005.png"}
    session = next(a for a in got if a.get("id") == "robot-1" and "frames" in a)
    assert session["frames"] == 4
    added = next(a for a in got if a.get("name") == "gate.png" and a.get("durable"))
    listing = next(a for a in got if "items" in a)
    assert listing["items"][0]["id"] == added["id"]  # sequence 0 is listed first, as said
    assert listing["total"] == 21
    job = next(a for a in got if a.get("kind") == "rebuild")
    assert job["state"] in {"queued", "running", "succeeded"}
    assert "frames 8" in stdout  # client replay's summary


def test_curl_stand_in_fails_on_http_errors_as_curl_does(tmp_path: Path) -> None:
    """Without curl the tour runs on the stand-in: it must refuse what it cannot honour and
    fail an HTTP error with the body printed, like ``curl --fail-with-body``."""
    run = [sys.executable, str(STAND_IN)]
    dead = f"http://127.0.0.1:{free_port()}/ready"
    r = subprocess.run([*run, dead], capture_output=True, text=True)
    assert r.returncode == 7
    r = subprocess.run([*run, "--insecure", dead], capture_output=True, text=True)
    assert r.returncode == 2 and "--insecure" in r.stderr
