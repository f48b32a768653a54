"""Whole-image descriptors of a photo: HOG of a thumbnail and VLAD of its SURF descriptors.

- HOG (Dalal & Triggs 2005) of the prepared photo shrunk to 128x64: 16x16 blocks of 8x8
  cells, 9 orientation bins, 3780 values, unit L2. The layout of a place's edges survives
  the change from day to night when the viewpoint is the same.
- VLAD (Jegou et al. 2010) over a vocabulary of ``VLAD_WORDS`` k-means centres of the map's own
  descriptors: per word the sum of the residuals of the descriptors assigned to it,
  normalised per word (intra-normalisation, Arandjelovic & Zisserman 2013), signed square
  root, then unit L2: (K * D,) float32. Two photos sharing many similar descriptors score a
  high cosine, without any one-to-one matching.

The vocabulary and every reference's VLAD are written with each generation (build, rebuild,
compaction); a reference added since is encoded with the base's vocabulary on load.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import faiss
import numpy as np

HOG_SIZE = (128, 64)  # thumbnail (width, height)
HOG_DIM = 3780  # 7 x 15 blocks x 4 cells x 9 bins
VLAD_WORDS = 64
KMEANS_ITERATIONS = 20


def hog_descriptor(gray: np.ndarray) -> np.ndarray:
    """(HOG_DIM,) float32 unit-L2 HOG of a (H, W) uint8 image's 128x64 thumbnail."""
    thumb = cv2.resize(gray, HOG_SIZE, interpolation=cv2.INTER_AREA)
    hog = np.asarray(cv2.HOGDescriptor(HOG_SIZE, (16, 16), (8, 8), (8, 8), 9).compute(thumb))
    hog = hog.reshape(-1)
    return (hog / (np.linalg.norm(hog) + 1e-9)).astype(np.float32)


def train_vocabulary(descriptors: np.ndarray, words: int = VLAD_WORDS, seed: int = 0) -> np.ndarray:
    """(K, D) float32 k-means centres of (N, D) descriptors; (0, D) when N < 4 K (too few
    descriptors to learn K words from). FAISS samples 256 descriptors per centre."""
    x = np.ascontiguousarray(descriptors, np.float32)
    d = x.shape[1] if x.ndim == 2 else 64
    if len(x) < 4 * words:
        return np.zeros((0, d), np.float32)
    km = faiss.Kmeans(d, words, niter=KMEANS_ITERATIONS, seed=seed, verbose=False)
    km.train(x)
    return np.ascontiguousarray(km.centroids, np.float32)


def vlad(descriptors: np.ndarray, vocabulary: np.ndarray) -> np.ndarray:
    """(K * D,) float32 unit-L2 VLAD of (N, D) descriptors; zeros when N = 0."""
    k, d = vocabulary.shape
    v = np.zeros((k, d), np.float64)
    x = np.asarray(descriptors, np.float32).reshape(-1, d)
    if len(x):
        # nearest word by squared distance; |x|^2 is the same for every word of a row
        score = x @ vocabulary.T - 0.5 * np.sum(vocabulary**2, axis=1)
        word = np.argmax(score, axis=1)
        # per word: the sum of its descriptors minus count x the word (one matrix product;
        # np.add.at, row by row, is many times slower)
        onehot = np.zeros((k, len(x)), np.float64)
        onehot[word, np.arange(len(x))] = 1.0
        counts = onehot.sum(axis=1)
        v = onehot @ x.astype(np.float64) - counts[:, None] * vocabulary.astype(np.float64)
    v /= np.linalg.norm(v, axis=1, keepdims=True) + 1e-12
    v = np.sign(v) * np.sqrt(np.abs(v))
    flat = v.reshape(-1)
    norm = np.linalg.norm(flat)
    return (flat / norm if norm > 0 else flat).astype(np.float32)


def vlad_many(descriptor_sets: Sequence[np.ndarray], vocabulary: np.ndarray) -> np.ndarray:
    """(M, K * D) float32: the VLAD of each of M descriptor sets."""
    k, d = vocabulary.shape
    if k == 0:
        return np.zeros((len(descriptor_sets), 0), np.float32)
    out = np.zeros((len(descriptor_sets), k * d), np.float32)
    for i, x in enumerate(descriptor_sets):
        out[i] = vlad(x, vocabulary)
    return out
