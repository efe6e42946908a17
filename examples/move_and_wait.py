"""Drive the stage from a lab script: move and wait, jog, close the loop, run 3 points.

Start the console first (``make run`` or ``microstage serve``), then::

    .venv/bin/python examples/move_and_wait.py [--url http://127.0.0.1:8000] [--token T]

It uses the typed client, ``server.client.Client``: every pose is (x µm, y µm, γ µrad)
relative to the rest pose; a refused move raises ``RefusedError`` naming the actuator and
limit (409), a wait that runs out ``MoveTimeoutError`` (408). The token, when the console
needs one, comes from ``--token`` or ``MICROSTAGE_TOKEN``.
"""

from __future__ import annotations

import argparse

from server.client import Client, MoveResult, RefusedError, Run, State


def show(label: str, state: State) -> None:
    m = state.measured
    where = (
        "no probe reading"
        if m is None
        else f"measured x={m.x_um:+8.3f} µm  y={m.y_um:+8.3f} µm  γ={m.gamma_urad:+9.2f} µrad"
    )
    print(f"{label:<28} loop={state.loop:<6} on_target={state.on_target!s:<5} {where}")


def arrived(moved: MoveResult) -> State:
    """The state a waited move answered with, on target."""
    if moved.state is None:
        raise RuntimeError(f"move {moved.move_id} was not waited for")
    return moved.state


def session(stage: Client) -> Run:
    """The whole scripted session; returns the finished run."""
    print(stage.health())
    stage.reset()  # clear a halt left by someone else; the stage stays where it is
    target = (2.0, -1.0, -300.0)
    moved = stage.move(*target, wait=True, timeout_s=5.0)  # PI: MOV, then WAITONT
    show("move to (2, -1, -300)", arrived(moved))

    jogged = stage.jog("x", 0.5)  # relative: +0.5 µm in x
    with stage.stream() as states:  # the first state on target after the jog
        state = states.wait_for(lambda s: s.move_id >= jogged.move_id and s.on_target, 5.0)
    show("jog x +0.5 µm", state)

    try:
        stage.move(30.0, 0.0, -300.0)
    except RefusedError as refused:
        limits = ", ".join(f"PZT{v.actuator} {v.limit}" for v in refused.violations)
        print(f"move to x = 30 µm: {refused.status_code} {refused.detail} [{limits}]")

    stage.set_loop("closed")  # eddy-current feedback on
    show("closed loop, same target", arrived(stage.move(*target)))

    run = stage.wait_run(stage.start_run(n=3, seed=1, loop="both").id, timeout_s=120.0)
    print(f"run {run.id}: {run.status}, {run.points_done} points")
    means, paper = run.mean_abs_error or {}, run.paper_mean_abs_error or {}
    for mode, err in means.items():
        ref = paper[mode]
        print(
            f"  {mode:<6} mean |error| x {err.x_um:.3f} µm (paper {ref.x_um}), "
            f"y {err.y_um:.3f} µm ({ref.y_um}), γ {err.gamma_urad:.2f} µrad ({ref.gamma_urad})"
        )
    lines = stage.run_csv(run.id).splitlines()
    print(f"  CSV: {len(lines) - 1} rows, columns {lines[0][:60]}…")
    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--token", default=None, help="access token (default: MICROSTAGE_TOKEN)")
    args = parser.parse_args()
    with Client(args.url, token=args.token, client_name="move_and_wait.py") as stage:
        session(stage)


if __name__ == "__main__":
    main()
