"""Strict image decoding: a truncated JPEG or PNG is an error, not a frame with grey rows.

libjpeg decodes a JPEG cut short with only a warning on stderr ("Premature end of JPEG file") and
fills the missing rows with grey, so OpenCV returns an image. A complete JPEG ends with the
end-of-image marker ``FF D9`` and a complete PNG with its ``IEND`` chunk: :func:`decode` checks the
ending before decoding, so every reader of frames (dataset check, finalise, loading, the importers)
refuses the same files with the same line.
"""

from __future__ import annotations

import cv2
import numpy as np

JPEG_START, JPEG_END = b"\xff\xd8", b"\xff\xd9"
PNG_START, PNG_END = b"\x89PNG\r\n\x1a\n", b"IEND\xaeB`\x82"


def truncation(data: bytes) -> str | None:
    """Why ``data`` (a JPEG or PNG file's bytes) is incomplete, or None (other formats are not judged)."""
    if data.startswith(JPEG_START) and not data.rstrip(b"\0").endswith(JPEG_END):
        return "truncated JPEG (no end-of-image marker FFD9)"
    if data.startswith(PNG_START) and not data.endswith(PNG_END):
        return "truncated PNG (no IEND chunk at its end)"
    return None


def decode(data: bytes, flags: int = cv2.IMREAD_UNCHANGED) -> tuple[np.ndarray | None, str | None]:
    """The decoded image (OpenCV channel order), or None and why it cannot be trusted."""
    if not data:
        return None, "cannot decode image (the file is empty)"
    why = truncation(data)
    if why is not None:
        return None, f"cannot decode image: {why}"
    image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if image is None:
        return None, "cannot decode image (corrupt or not an image)"
    return image, None
