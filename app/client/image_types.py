"""The content type of a photo told by its first bytes (magic numbers), not its file name.

A robot's frames are often saved without an extension, or as WebP: the server reads the
format from the bytes and takes any ``image/*`` type, so the client names the type the
bytes show and falls back to the file's extension only when they show none.
"""

from __future__ import annotations

from pathlib import Path

MAGIC = (
    (b"\xff\xd8\xff", "image/jpeg"),  # JPEG and MPO (a phone's multi-picture JPEG)
    (b"\x89PNG\r\n\x1a\n", "image/png"),
    (b"GIF87a", "image/gif"),
    (b"GIF89a", "image/gif"),
    (b"II*\x00", "image/tiff"),  # little-endian
    (b"MM\x00*", "image/tiff"),  # big-endian
    (b"BM", "image/bmp"),
)
SUFFIXES = {
    ".jpg": "image/jpeg",
    ".jpeg": "image/jpeg",
    ".png": "image/png",
    ".webp": "image/webp",
    ".tif": "image/tiff",
    ".tiff": "image/tiff",
    ".bmp": "image/bmp",
    ".gif": "image/gif",
    ".ppm": "image/x-portable-anymap",
    ".pgm": "image/x-portable-anymap",
}
READ = "JPEG, PNG, WebP, TIFF, BMP, GIF or PPM"  # what the server decodes
SNIFF_BYTES = 16


def sniffed_type(head: bytes) -> str | None:
    """The image/* type that a file's first bytes (at least SNIFF_BYTES) show, else None."""
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return "image/webp"
    if len(head) >= 3 and head[:1] == b"P" and head[1:2] in b"123456" and head[2:3].isspace():
        return "image/x-portable-anymap"  # PBM, PGM, PPM: 'P5\n...'
    return next((kind for magic, kind in MAGIC if head.startswith(magic)), None)


def image_type(data: bytes, name: str = "") -> str | None:
    """The content type of a photo's bytes; by ``name``'s extension when the bytes show no
    format the client knows; None when neither tells."""
    return sniffed_type(data[:SNIFF_BYTES]) or SUFFIXES.get(Path(name).suffix.lower())
