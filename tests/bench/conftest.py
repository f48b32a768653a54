"""What the benchmark smoke tests share: running a ``bench`` command for real, tiny, and
reading the figures it wrote with ``--json``."""

from __future__ import annotations

import csv
import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from app.cli import main


@pytest.fixture()
def bench(tmp_path: Path) -> Callable[..., dict[str, Any]]:
    """bench("http", "--map", DIR, ...) -> the figures of ``python -m app bench http ...``
    (asserting that it exits 0)."""

    def run(command: str, *argv: str | Path) -> dict[str, Any]:
        out = tmp_path / f"{command}.json"
        code = main(["bench", command, *map(str, argv), "--json", str(out)])
        assert code == 0, f"bench {command} exited {code}"
        figures: dict[str, Any] = json.loads(out.read_text())
        return figures

    return run


@pytest.fixture(scope="session")
def pose_queries(small_scene_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three odd photos of the small scene with their full cameras (poses.csv), the queries
    of the even-photo map."""
    out = tmp_path_factory.mktemp("pose-queries")
    with open(small_scene_dir / "poses.csv") as f:
        reader = csv.DictReader(f)
        fields = list(reader.fieldnames or ())
        rows = [r for r in reader if int(r["name"][:4]) % 2 == 1][::10][:3]
    for r in rows:
        shutil.copy(small_scene_dir / "images" / r["name"], out / r["name"])
    lines = [",".join(fields)] + [",".join(r[k] for k in fields) for r in rows]
    (out / "poses.csv").write_text("\n".join(lines) + "\n")
    return out
