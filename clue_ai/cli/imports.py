"""``clue-ai import``: convert the FAILURE dataset, ROS bags and plain recordings into native datasets."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from clue_ai.cli.common import CliState, progress_bar, state
from clue_ai.errors import ConfigError
from clue_ai.importers import ImportPlan, execute
from clue_ai.importers.common import parse_classes


def _quiet(ctx: click.Context, _param: click.Parameter, value: bool) -> bool:
    if value:
        ctx.ensure_object(CliState).quiet = True
    return value


def output_options(command: Callable) -> Callable:
    """The options every importer shares: where to write and how."""
    options = [
        click.option("--out", required=True, type=click.Path(path_type=Path), help="Native dataset folder to write."),
        click.option("--name", help="Dataset name (default: the --out folder's name)."),
        click.option("--append", is_flag=True, help="Add the episodes to the dataset already in --out."),
        click.option("--skip-bad", is_flag=True, help="Skip an episode that fails to convert (listed in the summary)."),
        click.option(
            "--frame-codec", type=click.Choice(["png", "jpg"]), default="png", show_default=True, help="Stored frames."
        ),
        click.option(
            "-q",
            "--quiet",
            is_flag=True,
            expose_value=False,
            callback=_quiet,
            help="Hide progress and per-episode notes.",
        ),
    ]
    for option in reversed(options):
        command = option(command)
    return command


def run_plan(plan: ImportPlan, out: Path, **kwargs: Any) -> None:
    """Write ``plan`` with a progress bar, then print the summary (per-episode notes are hidden by --quiet)."""
    with progress_bar("importing episodes", len(plan.jobs)) as advance:
        summary = execute(plan, out, advance=advance, **kwargs)
    for line in summary.note_lines():
        state().err.print(line, markup=False)
    for line in summary.lines():
        state().out.print(line, markup=False)


@click.group("import")
def import_group() -> None:
    """Convert real recordings into native datasets."""


@import_group.command("failure")
@click.argument("root", type=click.Path(path_type=Path))
@click.option(
    "--annotations", type=click.Path(path_type=Path), help="Folder or annotation.zip with <action>_annotation.txt."
)
@click.option(
    "--classes",
    "scheme",
    type=click.Choice(["outcome", "action-outcome"]),
    default="outcome",
    show_default=True,
    help="success/failure, or per action: place-success, place-failure, ...",
)
@click.option("--actions", help="Comma-separated subset of actions to import (default: all found).")
@click.option("--no-depth", is_flag=True, help="Do not import the depth tiffs.")
@click.option(
    "--depth-unit",
    type=click.Choice(["auto", "mm", "m"]),
    default="auto",
    show_default=True,
    help="Unit of float tiffs.",
)
@click.option("--fps", type=float, help="Time frames of bags that have no timestamp files by order at this rate.")
@output_options
def failure(
    root: Path,
    annotations: Path | None,
    scheme: str,
    actions: str | None,
    no_depth: bool,
    depth_unit: str,
    fps: float | None,
    out: Path,
    **kwargs: Any,
) -> None:
    """Import the FAILURE dataset (FINO-Net) at ROOT: imgs_awb/, depth_imgs/, audio/ and the annotations."""
    from clue_ai.importers.failure import plan_failure

    picked = [a.strip() for a in actions.split(",") if a.strip()] if actions else None
    plan = plan_failure(
        root,
        annotations=annotations,
        classes=scheme,
        actions=picked,
        depth=not no_depth,
        depth_unit=depth_unit,
        fps=fps,
    )
    run_plan(plan, out, **kwargs)


def _joint_range(text: str) -> tuple[float, float]:
    try:
        low, high = (float(v) for v in text.replace(",", ":").split(":"))
    except ValueError:
        raise ConfigError(f"--joint-range must be CLOSED:OPEN in joint units, got {text!r}") from None
    return low, high


@import_group.command("rosbag")
@click.argument("bags", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--label", help="Label of every bag given (or use --labels).")
@click.option(
    "--labels", "labels_csv", type=click.Path(path_type=Path), help="CSV episode,label[,task,...] by bag name."
)
@click.option("--classes", help="Comma-separated class list (default: the labels, or the appended dataset's).")
@click.option("--task", default="unknown", show_default=True, help="Task of the episodes.")
@click.option("--image-topic", help="sensor_msgs/Image or CompressedImage topic.")
@click.option("--audio-topic", help="audio_common_msgs/AudioData or AudioDataStamped topic.")
@click.option("--gripper-topic", help="baxter_core_msgs/EndEffectorState or sensor_msgs/JointState topic.")
@click.option("--audio-info-topic", help="audio_common_msgs/AudioInfo topic giving rate, format and channels.")
@click.option("--audio-rate", type=int, help="Audio sample rate in Hz (raw AudioData).")
@click.option("--audio-format", help="S16LE, S16BE, S32LE, S32BE, F32LE, F32BE, U8, S8 or MP3.")
@click.option("--audio-channels", type=int, default=1, show_default=True, help="Interleaved channels in raw audio.")
@click.option("--gripper-joints", help="Comma-separated finger joint names (JointState gripper topic).")
@click.option("--joint-range", default="0:0.04", show_default=True, help="Finger joint CLOSED:OPEN positions.")
@click.option("--force-scale", type=float, default=1.0, show_default=True, help="Newtons per unit of gripper force.")
@click.option("--time-source", type=click.Choice(["header", "bag"]), default="header", show_default=True)
@click.option("--frame-stride", type=int, default=1, show_default=True, help="Keep every N-th image message.")
@output_options
def rosbag(
    bags: tuple[Path, ...],
    label: str | None,
    labels_csv: Path | None,
    classes: str | None,
    task: str,
    image_topic: str | None,
    audio_topic: str | None,
    gripper_topic: str | None,
    audio_info_topic: str | None,
    audio_rate: int | None,
    audio_format: str | None,
    audio_channels: int,
    gripper_joints: str | None,
    joint_range: str,
    force_scale: float,
    time_source: str,
    frame_stride: int,
    out: Path,
    **kwargs: Any,
) -> None:
    """Import ROS1 .bag files or ROS2 bag folders (sqlite3 or mcap), one episode per bag."""
    from clue_ai.importers.rosbag import BagOptions, plan_rosbag

    options = BagOptions(
        image_topic=image_topic,
        audio_topic=audio_topic,
        gripper_topic=gripper_topic,
        audio_info_topic=audio_info_topic,
        audio_rate=audio_rate,
        audio_format=audio_format,
        audio_channels=audio_channels,
        gripper_joints=tuple(j.strip() for j in gripper_joints.split(",") if j.strip()) if gripper_joints else (),
        joint_range=_joint_range(joint_range),
        force_scale=force_scale,
        time_source=time_source,
        frame_stride=frame_stride,
    )
    plan = plan_rosbag(
        list(bags), options, label=label, labels_csv=labels_csv, task=task, classes=parse_classes(classes)
    )
    run_plan(plan, out, **kwargs)


@import_group.command("folder")
@click.argument("root", type=click.Path(path_type=Path))
@click.option("--labels", type=click.Path(path_type=Path), help="labels.csv (default: ROOT/labels.csv).")
@click.option("--classes", help="Comma-separated class list (default: the labels found).")
@click.option("--task", default="unknown", show_default=True, help="Task of episodes whose labels row names none.")
@click.option("--fps", type=float, help="Frame rate of image folders without frames.csv (overrides a video's).")
@output_options
def folder(
    root: Path, labels: Path | None, classes: str | None, task: str, fps: float | None, out: Path, **kwargs: Any
) -> None:
    """Import plain recordings: one subfolder per episode with a video or frames/, audio.wav, gripper.csv."""
    from clue_ai.importers.folder import plan_folder

    plan = plan_folder(root, labels=labels, task=task, fps=fps, classes=parse_classes(classes))
    run_plan(plan, out, **kwargs)
