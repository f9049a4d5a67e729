"""Drag-to-spline latency of the 3D designer, as a browser sees it.

Usage: ``python benchmarks/bench_designer.py [--quick] [--json]``.

A websocket client connects to a real designer (viser, port 0, the built-in 15-gate track)
exactly as the browser does, selects gate 6 (its own gizmo variant, with handles) and sends
the gizmo updates a drag sends (``TransformControlsUpdateMessage``: moved 5 cm at a time).
For each it measures the wall time from the send to the arrival of the frame that carries
the new ``/spline`` geometry. Two set-ups: the scene and planner alone, and with the live
MPC flight and its render thread streaming at the same time (what a user has). The process
(server and client) is pinned to one core. Reported: median, 90th percentile and max per
set-up, the solves per update, and (with the flight) the rates at which the drone's pose and
the MPC horizons were sent meanwhile. The issue's targets: median <= 20 ms on the built-in
track, pose >= 30 Hz, horizons >= 10 Hz; and <= 50 ms on a Split-S track where the clearance
repair is active (the UZH TOGT Split-S with the cpc quadrotor, its split's upper gate
dragged).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import viser
from common import start  # benchmarks/common.py
from websockets.asyncio.client import connect

from trackdesigner.app.flight import FlightSpec
from trackdesigner.core.track.model import Track
from trackdesigner.io.builtin import default_track
from trackdesigner.io.files import load_track
from trackdesigner.server.designer import Designer, gizmo_name
from trackdesigner.server.designer.protocol import camera_message, frame_payload, gizmo_update

CAMERA = camera_message()
GATE = 6
SPLIT_S = (Path(__file__).resolve().parents[1] / "trackdesigner" / "data" / "tracks"
           / "uzh_split_s_togt_gates.json")
SPLIT_GATE = 3  # Gate4, the upper gate of the split (stacked over Gate5)


async def measure(designer: Designer, moves: int, gate_index: int = GATE) -> list[float]:
    track = designer.track
    gate = np.array(track.gates[gate_index].position)
    q = [float(x) for x in track.gates[gate_index].quaternion_wxyz]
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
        while not designer.views:  # the browser's own view: its selection, its handles
            if time.monotonic() > deadline:
                raise RuntimeError("the designer did not register the client")
            await asyncio.sleep(0.01)
        client_id, view = next(iter(designer.views.items()))
        view.select(gate_index)  # as the Gate dropdown or a click on the gate does
        await asyncio.sleep(1.0)  # the initial scene and the handles have arrived
        for k in range(moves):
            pos = gate + np.array([0.0, 0.05 * ((k % 20) + 1), 0.0])
            msg = gizmo_update(gizmo_name(gate_index), pos, q, owner=client_id)
            arrived.clear()
            t0 = time.perf_counter()
            await ws.send(msg)
            await asyncio.wait_for(arrived.wait(), 10.0)
            latencies.append((time.perf_counter() - t0) * 1e3)
            await asyncio.sleep(0.03)  # a drag's updates come at the display rate
        task.cancel()
    return latencies


def run(fly: bool, moves: int, track: Track | None = None, vehicle: str = "racer",
        gate_index: int = GATE) -> dict[str, float]:
    designer = Designer(track or default_track(), port=0, fly=fly,
                        spec=FlightSpec(vehicle=vehicle))
    with contextlib.redirect_stdout(sys.stderr):  # viser's banner, not in the --json output
        designer.start()
    try:
        assert designer.editor is not None
        solves0, frames0, horizons0 = (designer.editor.solves, designer.frames,
                                       designer.horizon_frames)
        t0 = time.perf_counter()
        lat = asyncio.run(measure(designer, moves, gate_index))
        wall = time.perf_counter() - t0
        solves = designer.editor.solves - solves0
        pose_hz = (designer.frames - frames0) / wall
        horizon_hz = (designer.horizon_frames - horizons0) / wall
    finally:
        with contextlib.redirect_stdout(sys.stderr):
            designer.stop()
    return {"median_ms": statistics.median(lat), "p90_ms": float(np.percentile(lat, 90)),
            "max_ms": max(lat), "moves": moves, "solves": solves, "pose_hz": pose_hz,
            "horizon_hz": horizon_hz}


def main() -> int:
    args, _ = start(__doc__, "15 moves per set-up")
    moves = 15 if args.quick else 100
    cases = {"scene + planner": run(False, moves), "with the live MPC flight": run(True, moves),
             "Split-S (repair active)": run(False, moves, load_track(SPLIT_S), "cpc",
                                            SPLIT_GATE)}
    if args.json:
        print(json.dumps({"cases": cases}))
        return 0
    print("drag -> new spline at the websocket client, built-in 15-gate track (and the UZH "
          "Split-S, cpc, dragging the split's upper gate)")
    for name, c in cases.items():
        print(f"  {name:26s} median {c['median_ms']:6.2f} ms   p90 {c['p90_ms']:6.2f} ms   "
              f"max {c['max_ms']:6.2f} ms   ({c['solves']} solves / {c['moves']} moves)")
    flight = cases["with the live MPC flight"]
    print(f"  drone pose sent at {flight['pose_hz']:.1f} Hz, MPC horizons at "
          f"{flight['horizon_hz']:.1f} Hz (during the drag)")
    print("targets: median <= 20 ms; pose >= 30 Hz, horizons >= 10 Hz; Split-S median <= 50 ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
