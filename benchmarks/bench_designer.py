"""Drag-to-spline latency of the 3D designer, as a browser sees it.

Usage: ``python benchmarks/bench_designer.py [--quick] [--json]``.

A websocket client connects to a real designer (viser, port 0, the built-in 15-gate track)
exactly as the browser does, and sends the gizmo updates a drag sends
(``TransformControlsUpdateMessage``: gate 6 moved 5 cm at a time). For each it measures the
wall time from the send to the arrival of the frame that carries the new ``/spline``
geometry. Two set-ups: the scene and planner alone, and with the live MPC flight and its
render thread streaming at the same time (what a user has). Reported: median, 90th
percentile and max per set-up, and the solves per update. The issue's target: median
<= 20 ms on the built-in track.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import statistics
import sys
import time

import msgspec
import numpy as np
import viser
import zstandard
from websockets.asyncio.client import connect

from trackdesigner.builtin import default_track
from trackdesigner.cli import limit_blas_threads
from trackdesigner.server.designer import Designer, gizmo_name

CAMERA = msgspec.msgpack.encode({
    "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, -20.0, 10.0],
    "fov": 1.0, "near": 0.01, "far": 1000.0, "image_height": 720, "image_width": 1280,
    "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, 0.0, 1.0]})
GATE = 6


def frame_payload(raw: bytes) -> bytes:
    """The decompressed msgpack part of a viser 1.x server frame (b"" if not one)."""
    if not isinstance(raw, bytes | bytearray) or len(raw) < 16:
        return b""
    size = int.from_bytes(raw[8:16], "little")
    try:
        return zstandard.ZstdDecompressor().decompressobj().decompress(bytes(raw[16:16 + size]))
    except zstandard.ZstdError:
        return b""


async def measure(designer: Designer, moves: int) -> list[float]:
    track = designer.track
    gate = np.array(track.gates[GATE].position)
    q = [float(x) for x in track.gates[GATE].quaternion_wxyz]
    url = f"ws://127.0.0.1:{designer.port}"
    latencies: list[float] = []
    async with connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
        arrived = asyncio.Event()

        async def drain() -> None:
            async for raw in ws:
                body = frame_payload(raw)
                if b"/spline" in body and b"points" in body:
                    arrived.set()

        task = asyncio.create_task(drain())
        await ws.send(CAMERA)
        deadline = time.monotonic() + 10.0
        while not designer.server.get_clients():  # type: ignore[union-attr]
            if time.monotonic() > deadline:
                raise RuntimeError("the designer did not register the client")
            await asyncio.sleep(0.01)
        await asyncio.sleep(1.0)  # the initial scene has arrived
        for k in range(moves):
            pos = gate + np.array([0.0, 0.05 * ((k % 20) + 1), 0.0])
            msg = msgspec.msgpack.encode({
                "type": "TransformControlsUpdateMessage", "name": gizmo_name(GATE),
                "wxyz": q, "position": [float(x) for x in pos], "owner": ""})
            arrived.clear()
            t0 = time.perf_counter()
            await ws.send(msg)
            await asyncio.wait_for(arrived.wait(), 10.0)
            latencies.append((time.perf_counter() - t0) * 1e3)
            await asyncio.sleep(0.03)  # a drag's updates come at the display rate
        task.cancel()
    return latencies


def run(fly: bool, moves: int) -> dict[str, float]:
    designer = Designer(default_track(), port=0, fly=fly)
    with contextlib.redirect_stdout(sys.stderr):  # viser's banner, not in the --json output
        designer.start()
    try:
        assert designer.editor is not None
        solves0 = designer.editor.solves
        lat = asyncio.run(measure(designer, moves))
        solves = designer.editor.solves - solves0
    finally:
        with contextlib.redirect_stdout(sys.stderr):
            designer.stop()
    return {"median_ms": statistics.median(lat), "p90_ms": float(np.percentile(lat, 90)),
            "max_ms": max(lat), "moves": moves, "solves": solves}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="15 moves per set-up")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    limit_blas_threads()
    moves = 15 if args.quick else 100
    cases = {"scene + planner": run(False, moves), "with the live MPC flight": run(True, moves)}
    if args.json:
        print(json.dumps({"cases": cases}))
        return 0
    print("drag -> new spline at the websocket client, built-in 15-gate track")
    for name, c in cases.items():
        print(f"  {name:26s} median {c['median_ms']:6.2f} ms   p90 {c['p90_ms']:6.2f} ms   "
              f"max {c['max_ms']:6.2f} ms   ({c['solves']} solves / {c['moves']} moves)")
    print("target: median <= 20 ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
