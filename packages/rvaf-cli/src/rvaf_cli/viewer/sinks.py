"""Where a recording goes: an ``.rrd`` file (headless), a spawned native viewer, or a web
viewer served from this process.

``--save`` uses rerun's own file sink on a temporary file beside the target, renamed into place
once the recording is flushed and closed, so an interrupted ``rvaf view`` never leaves a
partial ``.rrd`` under the name asked for. The web viewer uses ``serve_relay`` (rerun 0.47's
name for what earlier releases called ``serve_grpc``, still there as a deprecated alias).
"""

from __future__ import annotations

import contextlib
import os
import sys
import urllib.parse
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import rerun as rr

from rvaf_core.atomic_files import fsync_dir, temp_name

APPLICATION_ID = "rvaf"  # the viewer keeps one layout (blueprint) per application id
RRD_SUFFIX = ".rrd"
WEB_PORT = 9090  # rerun's default; fixed, so that the URL printed is the one served
SinkKind = Literal["save", "spawn", "serve"]


class ViewSinkError(ValueError):
    """No usable sink: conflicting flags, a bad ``--save`` name, or no display."""


@dataclass(frozen=True)
class SinkChoice:
    """Where the recording goes and, for ``save``, the file."""

    kind: SinkKind
    path: Path | None = None  # the .rrd file for "save"
    bind_ip: str = "127.0.0.1"  # for "serve": only this machine can connect

    def __post_init__(self) -> None:
        if (self.kind == "save") != (self.path is not None):
            raise ViewSinkError(f"a {self.kind!r} sink takes a path only when saving")
        if self.path is not None and self.path.suffix != RRD_SUFFIX:
            raise ViewSinkError(
                f"--save {self.path}: rerun recordings end in {RRD_SUFFIX} (the viewer opens "
                f"files by their suffix); give e.g. {self.path.with_suffix(RRD_SUFFIX)}"
            )


def has_display() -> bool:
    """Whether a native viewer could open a window here (X11 or Wayland on Linux)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True  # macOS and Windows have a desktop unless someone says otherwise


def choose_sink(save: Path | None, serve: bool, *, display: bool | None = None) -> SinkChoice:
    """The sink the flags ask for: ``--save`` → file, ``--serve`` → web viewer, neither → a
    spawned viewer when a display exists, else ``ViewSinkError`` saying what to pass."""
    if save is not None and serve:
        raise ViewSinkError("give --save FILE.rrd or --serve, not both")
    if save is not None:
        return SinkChoice("save", Path(save))
    if serve:
        return SinkChoice("serve")
    if has_display() if display is None else display:
        return SinkChoice("spawn")
    raise ViewSinkError(
        "no display to open the viewer on ($DISPLAY and $WAYLAND_DISPLAY are unset): pass "
        "--save FILE.rrd to write the recording, or --serve to serve the web viewer"
    )


@dataclass(frozen=True)
class OpenRecording:
    """A recording stream connected to its sink."""

    stream: rr.RecordingStream
    viewer_url: str | None = None  # the web viewer's address, for "serve"


@contextlib.contextmanager
def open_recording(choice: SinkChoice, *, name: str) -> Iterator[OpenRecording]:
    """A new recording called ``name`` connected to ``choice``, closed (and, when saving,
    renamed into place) when the block ends without an error; on an error a saved recording's
    temporary file is removed and nothing is left under the name asked for."""
    stream = rr.RecordingStream(APPLICATION_ID)
    if choice.kind != "save":
        viewer_url = _connect_viewer(stream, choice)
        stream.send_recording_name(name)
        yield OpenRecording(stream, viewer_url)
        stream.flush()
        return
    assert choice.path is not None  # SinkChoice checks it
    final = choice.path
    temp = final.with_name(temp_name(final.name))
    final.parent.mkdir(parents=True, exist_ok=True)
    try:
        stream.save(temp)
        stream.send_recording_name(name)
        yield OpenRecording(stream)
        stream.flush()
        stream.disconnect()  # closes the file and writes its footer
        _fsync_file(temp)
        os.replace(temp, final)
    except BaseException:
        stream.disconnect()
        temp.unlink(missing_ok=True)
        raise
    fsync_dir(final.parent)


def _connect_viewer(stream: rr.RecordingStream, choice: SinkChoice) -> str | None:
    if choice.kind == "spawn":
        stream.spawn()
        return None
    relay = stream.serve_relay(bind_ip=choice.bind_ip)
    rr.serve_web_viewer(
        bind_ip=choice.bind_ip, web_port=WEB_PORT, open_browser=False, connect_to=relay
    )
    return f"http://{choice.bind_ip}:{WEB_PORT}/?url={urllib.parse.quote(relay, safe='')}"


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
