"""viser's websocket protocol as a browser speaks it, for scripts and tests that drive the
designer without a browser (``benchmarks/bench_designer.py``, the websocket tests).

viser 1.x frames from the server: two little-endian uint64 sizes, the zstd-compressed msgpack
of the messages, then the raw array buffers. Messages to the server are plain msgpack.
"""

from __future__ import annotations

from collections.abc import Sequence

import msgspec
import zstandard


def frame_payload(raw: bytes) -> bytes:
    """The decompressed msgpack part of a server frame (b"" if ``raw`` is not one)."""
    if not isinstance(raw, bytes | bytearray) or len(raw) < 16:
        return b""
    size = int.from_bytes(raw[8:16], "little")
    try:
        return zstandard.ZstdDecompressor().decompressobj().decompress(bytes(raw[16:16 + size]))
    except zstandard.ZstdError:
        return b""


def camera_message(width_px: int = 1280, height_px: int = 720) -> bytes:
    """A browser's first message (its camera): viser counts the client as connected."""
    return msgspec.msgpack.encode({
        "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0],
        "position": [0.0, -20.0, 10.0], "fov": 1.0, "near": 0.01, "far": 1000.0,
        "image_height": height_px, "image_width": width_px, "look_at": [0.0, 0.0, 0.0],
        "up_direction": [0.0, 0.0, 1.0]})


def gizmo_update(name: str, position: Sequence[float], wxyz: Sequence[float],
                 owner: int | str = "") -> bytes:
    """What a browser sends while a transform gizmo is dragged (world m, wxyz). ``owner``: the
    scope of the gizmo's variant the browser drags, its client id for its own variant (the
    designer's selected gate), "" for a shared one."""
    return msgspec.msgpack.encode({
        "type": "TransformControlsUpdateMessage", "name": name,
        "wxyz": [float(x) for x in wxyz], "position": [float(x) for x in position],
        "owner": str(owner)})
