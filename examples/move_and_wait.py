"""Drive the stage from a lab script: move and wait, jog, close the loop, run 3 points.

Start the console first (``make run`` or ``microstage serve``), then::

    .venv/bin/python examples/move_and_wait.py [--url http://127.0.0.1:8000] [--token T]

Every pose is (x µm, y µm, γ µrad) relative to the rest pose. A refused move answers 409
with the actuator and limit that forbid it; a wait that runs out answers 408.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import httpx


def show(label: str, state: dict[str, Any]) -> None:
    m = state["measured"]
    print(
        f"{label:<28} loop={state['loop']:<6} on_target={state['on_target']!s:<5} "
        f"measured x={m['x_um']:+8.3f} µm  y={m['y_um']:+8.3f} µm  γ={m['gamma_urad']:+9.2f} µrad"
    )


def session(api: httpx.Client) -> dict[str, Any]:
    """The whole scripted session; returns the finished run."""
    print(api.get("/api/health").json())
    api.post("/api/reset")  # clear a halt left by someone else; the stage stays where it is
    target = {"x_um": 2.0, "y_um": -1.0, "gamma_urad": -300.0}
    moved = api.post("/api/move", json={**target, "wait": True, "timeout_s": 5}).json()
    show("move to (2, -1, -300)", moved["state"])

    api.post("/api/jog", json={"axis": "x", "step": 0.5})  # relative: +0.5 µm in x
    time.sleep(0.2)
    show("jog x +0.5 µm", api.get("/api/state").json())

    refused = api.post("/api/move", json={"x_um": 30.0, "y_um": 0.0, "gamma_urad": -300.0})
    print(f"move to x = 30 µm: {refused.status_code} {refused.json()['detail']}")

    api.put("/api/loop", json={"mode": "closed"})  # eddy-current feedback on
    moved = api.post("/api/move", json={**target, "wait": True}).json()
    show("closed loop, same target", moved["state"])

    run_id = api.post("/api/runs", json={"n": 3, "seed": 1, "loop": "both"}).json()["id"]
    run: dict[str, Any] = api.get(f"/api/runs/{run_id}").json()
    while run["status"] == "running":
        time.sleep(0.25)
        run = api.get(f"/api/runs/{run_id}").json()
    print(f"run {run_id}: {run['status']}, {run['points_done']} points")
    for mode, err in run["mean_abs_error"].items():
        paper = run["paper_mean_abs_error"][mode]
        print(
            f"  {mode:<6} mean |error| x {err['x_um']:.3f} µm (paper {paper['x_um']}), "
            f"y {err['y_um']:.3f} µm ({paper['y_um']}), γ {err['gamma_urad']:.2f} µrad "
            f"({paper['gamma_urad']})"
        )
    csv_text = api.get(f"/api/runs/{run_id}/csv").text
    print(f"  CSV: {len(csv_text.splitlines()) - 1} rows, columns {csv_text.splitlines()[0][:60]}…")
    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--token", default=None, help="access token, when the server needs one")
    args = parser.parse_args()
    headers = {"X-Client": "move_and_wait.py"}
    if args.token:
        headers["Authorization"] = f"Bearer {args.token}"
    with httpx.Client(base_url=args.url, headers=headers, timeout=30) as api:
        session(api)


if __name__ == "__main__":
    main()
