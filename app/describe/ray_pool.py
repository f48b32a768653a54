"""Features of many map photos on a Ray cluster (``map build ... --ray ADDRESS``).

The same extraction as ``app.describe.pool``, one task per photo spread over every worker of
the cluster: the photo's bytes travel with its task (a worker need not see the builder's
files), each worker describes with one SURF and one OpenCV thread as a local pool process does
(``extract.single_threaded``), so a photo's features are the same bytes wherever it is described,
and the map written from them is the map a local build writes. ``progress(done, total)``
counts the photos done over the whole cluster, in the order they finish. A task whose worker
dies (a lost node, a killed process) is run again elsewhere, up to ``MAX_RETRIES`` times;
only a photo that fails every time fails the build, naming it.

A task's result is copied out of the object store as it arrives: Ray hands its numpy arrays
back as read-only views of the store, which keep the result pinned there while the build holds
it (5,160 photos' features are ~1 GB, a worker's store a few hundred MB: the store spills to
disk and the build crawls). Photo bytes in flight are bounded too (``IN_FLIGHT_BYTES``).

Ray is an optional extra: ``pip install '.[cluster]'``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from app.describe.config import ExtractConfig
from app.describe.extract import ImageFeatures
from app.describe.spool import FeatureSpool, finished, stored_or_list
from app.progress import ProgressFn

MAX_RETRIES = 4  # runs of a task whose worker died, beyond the first
IN_FLIGHT = 64  # tasks submitted ahead of those done: bounds the photos held by the cluster
IN_FLIGHT_BYTES = 64 << 20  # and their photos' bytes (at least one task whatever its size)


def _ray() -> Any:
    try:
        import ray
    except ImportError as exc:  # the optional extra
        raise RuntimeError(
            "a build on a Ray cluster needs Ray: pip install -c constraints.txt '.[cluster]'"
        ) from exc
    return ray


def describe_bytes(data: bytes, name: str, config: ExtractConfig) -> ImageFeatures:
    """One photo's features from its file's bytes, as ``describe_file`` gives them."""
    import cv2
    import numpy as np

    from app.describe.extract import describe_gray, single_threaded
    from app.errors import InvalidSource
    from app.features import to_gray

    single_threaded()
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InvalidSource(f"image {name!r} cannot be read as an image")
    return describe_gray(np.ascontiguousarray(to_gray(image)), config)


def _owned(f: ImageFeatures) -> ImageFeatures:
    """The features in this process's own memory, not views of the object store."""
    import numpy as np

    copies: dict[str, Any] = {k: np.array(v) for k, v in f.arrays().items()}
    return dataclasses.replace(f, **copies)


def _result(ray: Any, ref: Any, path: Path) -> ImageFeatures:
    """A task's features, copied out of the object store; its own error as it was raised (an
    unreadable photo), or one naming the photo when its worker died more than ``MAX_RETRIES``
    times."""
    try:
        return _owned(ray.get(ref))
    except ray.exceptions.RayTaskError as exc:
        cause = getattr(exc, "cause", None)
        raise (cause if isinstance(cause, Exception) else exc) from None
    except ray.exceptions.RayError as exc:
        raise RuntimeError(
            f"photo {path.name}: its worker was lost {MAX_RETRIES + 1} times ({exc}); "
            "check the cluster and build again"
        ) from exc


def extract_on_ray(
    paths: Sequence[Path],
    config: ExtractConfig,
    address: str,
    progress: ProgressFn | None = None,
    bar: bool = False,
    spool: FeatureSpool | None = None,
) -> Sequence[ImageFeatures]:
    """Features of every path, in order, described on the Ray cluster at ``address``; into
    ``spool`` as they arrive when given (``app.describe.pool.extract_all``)."""
    ray = _ray()
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, logging_level="ERROR", log_to_driver=False)
    task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(describe_bytes)
    total = len(paths)
    out = stored_or_list(spool, total)
    tq = None
    if bar:
        from tqdm import tqdm

        tq = tqdm(total=total, desc="extract (ray)", unit="img")
    try:
        pending: dict[Any, tuple[int, int]] = {}  # ref -> (photo, its bytes)
        nxt = done = held = 0
        while done < total:
            while (
                nxt < total and len(pending) < IN_FLIGHT and (not pending or held < IN_FLIGHT_BYTES)
            ):
                p = Path(paths[nxt])
                data = p.read_bytes()
                pending[task.remote(data, p.name, config)] = (nxt, len(data))
                held += len(data)
                nxt += 1
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                n, size = pending.pop(ref)
                held -= size
                out[n] = _result(ray, ref, Path(paths[n]))
                done += 1
                if tq is not None:
                    tq.update(1)
                if progress is not None:
                    progress(done, total)
    finally:
        if tq is not None:
            tq.close()
        if started:
            ray.shutdown()
    return finished(out)
