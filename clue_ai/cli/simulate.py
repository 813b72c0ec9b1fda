"""``clue-ai simulate``: generate the physics-simulated benchmark dataset."""

from __future__ import annotations

from pathlib import Path

import click

from clue_ai.cli.common import progress_bar, state


@click.command("simulate")
@click.option("--out", "out", required=True, type=click.Path(path_type=Path), help="Dataset folder to write.")
@click.option(
    "--counts",
    default="paper",
    show_default=True,
    help="'paper' (249 episodes in the paper's class sizes) or N episodes per class.",
)
@click.option("--seed", default=0, show_default=True, type=int, help="Dataset seed; same seed, same data.")
@click.option("--workers", default=1, show_default=True, type=int, help="Parallel simulation processes.")
@click.option("--width", default=640, show_default=True, type=int, help="Camera image width.")
@click.option("--height", default=480, show_default=True, type=int, help="Camera image height.")
@click.option("--camera-hz", default=1.0, show_default=True, type=float, help="Camera frame rate.")
@click.option("--depth/--no-depth", default=True, show_default=True, help="Record depth images too.")
@click.option("--clean", is_flag=True, help="No sensor models: the physics' exact signals (for debugging).")
def simulate(
    out: Path, counts: str, seed: int, workers: int, width: int, height: int, camera_hz: float, depth: bool, clean: bool
) -> None:
    """Simulate a benchmark dataset into OUT; an interrupted run with the same settings resumes."""
    from clue_ai.sim import generate_dataset, parse_counts  # pybullet prints a banner on import: only here

    parsed = parse_counts(counts)
    with progress_bar("simulating episodes", None) as advance:

        def on_start(done: int, total: int) -> None:
            """The bar's size is known once the episodes already on disk (an interrupted run) are counted."""
            if done:
                state().err.print(f"resuming: {done} of {total} episodes already written")
            advance.start(total, done)

        fingerprint = generate_dataset(
            out,
            counts=parsed,
            seed=seed,
            workers=workers,
            width=width,
            height=height,
            camera_hz=camera_hz,
            depth=depth,
            clean=clean,
            on_start=on_start,
            progress=advance,
        )
    state().out.print(f"wrote {sum(parsed.values())} episodes to {out} (fingerprint {fingerprint})", markup=False)
