"""The ``mmteleop`` command line: one entry point, ``--help`` on every command."""

from __future__ import annotations

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(
    help="Shared teleoperation of robot arms under large time-varying delays.",
    no_args_is_help=True,
    add_completion=False,
)
out = Console()


@app.callback()
def _root() -> None:
    """Shared teleoperation of robot arms under large time-varying delays."""


@app.command()
def arms() -> None:
    """List the selectable arms with their joints and limits."""
    from robot_model.arms import available_arms
    from robot_model.model import load_arm

    table = Table("arm", "joints", "effort limits [N m]", "velocity limits [rad/s]")
    for name in available_arms():
        arm = load_arm(name)
        table.add_row(
            name,
            str(arm.nq),
            " ".join(f"{x:g}" for x in arm.limits.effort),
            " ".join(f"{x:g}" for x in arm.limits.velocity),
        )
    out.print(table)


@app.command()
def up(
    duration: float = typer.Option(20.0, help="Virtual seconds to run the arm demo."),
    delay: float = typer.Option(8.0, help="Uplink and downlink delay of the demo console [s]."),
    arm: str = typer.Option("panda", help="Arm to simulate."),
    seed: int = typer.Option(0, help="Seed of the model mismatch and sensor noise."),
) -> None:
    """Run the system. For now: a headless demo of the simulated arm and a delayed ghost."""
    import numpy as np

    from robot_model.executor import Executor
    from robot_model.plant import Plant, PlantConfig
    from robot_model.predictor import FastPredictor

    cfg = PlantConfig(arm=arm, seed=seed)
    plant = Plant(cfg)
    executor = Executor(plant)
    ghost = FastPredictor(cfg)
    home = np.array(plant.q)
    period = cfg.period_s
    t_plan = period * np.arange(1, round(duration / period) + 1)
    amp = 0.3 * np.ones(plant.arm.nq)
    qs = home + amp * np.sin(2 * np.pi * t_plan[:, None] / 10.0) * np.minimum(1, t_plan / 3)[:, None]
    items = [(float(t) + delay, q) for t, q in zip(t_plan, qs, strict=True)]
    # Sent at t=0, the sequence reaches the arm after `delay`; t_e = t_s + tau_T (Eq. 12).
    result = executor.submit("demo", "c1", [(t, q) for t, q in items], now=delay)
    ghost.add_setpoints((i, t, q) for i, (t, q) in enumerate(items))
    measurements: list = []
    table = Table("t [s]", "measured age [s]", "|ghost - true| [mdeg]", "|last measured - true| [mdeg]")
    ghost.update(plant.measure())
    for t in np.arange(period, duration + 2 * delay, period):
        executor.advance_to(float(t))
        measurements.append(plant.measure())
        while measurements and measurements[0].t_m <= t - delay:
            ghost.update(measurements.pop(0))
        if round(t / period) % round(2.0 / period) == 0:
            q_ghost, _ = ghost.state_at(float(t))
            last = ghost.last_measurement
            assert last is not None
            err = np.degrees(np.abs(q_ghost - plant.q)).mean() * 1e3
            naive = np.degrees(np.abs(last.q - plant.q)).mean() * 1e3
            table.add_row(f"{t:.1f}", f"{t - last.t_m:.2f}", f"{err:.3f}", f"{naive:.1f}")
    out.print(f"[bold]{arm}[/]: {len(result.accepted)} setpoints queued, {len(result.rejected)} rejected")
    out.print(table)


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
