"""A map build's features on disk while the build runs, not in its memory.

A build reads every photo's features several times after extracting them (the rows, the
index, the whole-image descriptors, the pose points): held in a list they cost the builder
~250 KB a photo (5,160 photos: ~1.4 GB; a 50,000-photo tile ~12 GB). ``FeatureSpool`` keeps
each photo's features in a file of its own as it is extracted and reads it back when asked,
so that the builder holds a photo or two at a time and the page cache the rest (the disk the
spool is on needs about as much room as the features; it is removed with the build).

The files are pickles of ``ImageFeatures`` (protocol 5: each array one copy in, one out;
~0.2 ms a photo to read), written and read by the same build in its own directory and never
kept: not a storage format.
"""

from __future__ import annotations

import os
import pickle
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, overload

from app.describe.extract import ImageFeatures


class FeatureSpool(Sequence[ImageFeatures]):
    """``n`` photos' features by index, each in ``directory/NNNNNNNN.pkl``; ``spool[i] = f``
    stores one (in any order), ``spool[i]`` reads it back (IndexError for one not stored)."""

    def __init__(self, directory: Path, n: int) -> None:
        self.directory = Path(directory)
        self._n = int(n)
        self._stored = bytearray(self._n)
        self.directory.mkdir(parents=True, exist_ok=False)

    def _path(self, i: int) -> Path:
        return self.directory / f"{i:08d}.pkl"

    def _index(self, i: int) -> int:
        j = i + self._n if i < 0 else i
        if not 0 <= j < self._n:
            raise IndexError(f"photo {i} of {self._n}")
        return j

    def __setitem__(self, i: int, features: ImageFeatures) -> None:
        j = self._index(i)
        tmp = self.directory / f".{j:08d}.tmp"
        with open(tmp, "wb") as f:
            pickle.dump(features, f, protocol=5)
        os.replace(tmp, self._path(j))
        self._stored[j] = 1

    def __len__(self) -> int:
        return self._n

    @overload
    def __getitem__(self, i: int) -> ImageFeatures: ...
    @overload
    def __getitem__(self, i: slice) -> list[ImageFeatures]: ...
    def __getitem__(self, i: Any) -> Any:
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(self._n))]
        j = self._index(i)
        if not self._stored[j]:
            raise IndexError(f"photo {j} of {self._n} was not stored")
        with open(self._path(j), "rb") as f:
            got = pickle.load(f)
        if not isinstance(got, ImageFeatures):
            raise TypeError(f"{self._path(j)} holds a {type(got).__name__}, not features")
        return got

    def __iter__(self) -> Iterator[ImageFeatures]:
        for k in range(self._n):
            yield self[k]

    def complete(self) -> bool:
        """Whether every photo's features are stored."""
        return all(self._stored)

    def remove(self) -> None:
        """Delete the spool's files (the spool is unusable after)."""
        shutil.rmtree(self.directory, ignore_errors=True)


def stored_or_list(spool: FeatureSpool | None, n: int) -> Any:
    """Where an extraction puts ``n`` results: the spool, or a list of that length."""
    return spool if spool is not None else [None] * n


def finished(out: Any) -> Sequence[ImageFeatures]:
    """An extraction's results from what ``stored_or_list`` gave it."""
    if isinstance(out, FeatureSpool):
        return out
    return [f for f in out if f is not None]
