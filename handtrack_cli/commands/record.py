"""``handtrack record``: capture a session live from a Kinect v1 or a RealSense camera.

Test hook (hidden options, documented here and in :mod:`handtrack_cli.record`):
``--driver-factory MODULE:CALLABLE`` replaces the camera by whatever
:class:`~handtrack_cli.record.Driver` that callable returns, built with the
keyword arguments of ``--driver-options JSON``. The test suite uses it to run
this command against a synthetic camera (tests/test_record.py).
"""

from __future__ import annotations

from pathlib import Path

import click

from ..capture.drivers import (
    DEVICES,
    load_driver_factory,
    open_driver,
    parse_driver_options,
)
from ..capture.preview import Preview
from ..capture.recorder import STOP_DEVICE_LOST, STOP_DISK, Recorder
from ..errors import DeviceError, SessionError
from ._common import echo, progress


@click.command("record")
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option("--device", type=click.Choice(DEVICES), default="auto", show_default=True,
              help="Camera driver; auto tries RealSense, then Kinect v1.")
@click.option("--frames", type=int, default=None, help="Stop after this many frames.")
@click.option("--seconds", type=float, default=None, help="Stop after this many seconds.")
@click.option("--preview", is_flag=True, help="Show the live RGB and depth in a window (needs a display).")
@click.option("--queue-frames", type=int, default=64, show_default=True,
              help="Frames that may wait for the disk before new ones are dropped.")
@click.option("--overwrite", is_flag=True, help="Replace a session already in OUT.")
@click.option("--driver-factory", hidden=True, default=None,
              help="Test hook: MODULE:CALLABLE returning a handtrack_cli.record.Driver.")
@click.option("--driver-options", hidden=True, default=None, help="Test hook: JSON keyword arguments.")
def record_command(out, device, frames, seconds, preview, queue_frames, overwrite, driver_factory, driver_options):
    """Record a session into OUT from a depth camera.

    Depth is registered to the colour grid and stored in millimetres
    (formats.md 1). Stops at --frames or --seconds, or on Ctrl-C; a camera
    that disconnects or a full disk also end the recording. In every case OUT
    is a valid session holding every frame written, and session.json is kept
    current while recording. Frames the disk cannot keep up with are dropped
    (never waited for) and counted.

    Drivers are optional: pip install 'handtrack[realsense]', or
    apt-get install libfreenect-dev && pip install 'handtrack[kinect]'.
    """
    if frames is not None and seconds is not None:
        raise click.UsageError("give --frames or --seconds, not both")
    if frames is not None and frames < 1:
        raise click.BadParameter(f"must be >= 1, got {frames}", param_hint="--frames")
    if seconds is not None and not seconds > 0:
        raise click.BadParameter(f"must be > 0, got {seconds}", param_hint="--seconds")
    if queue_frames < 1:
        raise click.BadParameter(f"must be >= 1, got {queue_frames}", param_hint="--queue-frames")
    if (out / "session.json").exists() and not overwrite:
        raise SessionError("already holds a session (choose another directory or --overwrite)", out)
    window = Preview() if preview else None  # fails before the camera is opened
    if driver_factory:
        driver = load_driver_factory(driver_factory, parse_driver_options(driver_options))
    else:
        driver = open_driver(device)
    try:
        recorder = Recorder(driver, out, queue_frames=queue_frames, overwrite=overwrite)
    except BaseException:
        driver.stop()
        raise
    echo(f"recording {driver.describe()} into {out} (Ctrl-C to stop)")
    bar = progress(total=frames, desc="recording")

    def tick(rec: Recorder) -> None:
        bar.update(rec.writer.info.frame_count - bar.n)
        bar.set_postfix(dropped=rec.dropped, refresh=False)
        if window is not None:
            window(rec)

    try:
        result = recorder.run(max_frames=frames, max_seconds=seconds, on_tick=tick)
    finally:
        bar.close()
        if window is not None:
            window.close()
    rate = result.written / result.duration_s if result.duration_s > 0 else 0.0
    summary = (f"{result.written} frames in {result.duration_s:.1f} s ({rate:.1f} fps written), "
               f"{result.dropped} dropped"
               + (f", {result.lost_to_write_error} not written" if result.lost_to_write_error else "")
               + f"; stopped: {result.stop_reason}")
    if result.stop_reason == STOP_DEVICE_LOST:
        raise DeviceError(f"camera lost ({result.detail}); {out} is a valid session of {summary}")
    if result.stop_reason == STOP_DISK:
        raise SessionError(f"cannot write ({result.detail}); the session is valid with {summary}", out)
    echo(f"wrote {out}: {summary}")


COMMANDS = [record_command]
