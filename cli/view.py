"""``trackagent view FILE.rrd``: serve a saved Rerun recording in the web viewer (headless,
loopback by default), as ``track --viz`` serves a live one."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from trackagent.cli.common import bind_option, console, friendly, serve_config


@friendly
def view_cmd(
    recording: Path = typer.Argument(..., metavar="FILE.rrd", help="A Rerun recording (track / inspect --save)."),
    bind: str = bind_option(),
    serve_seconds: Optional[float] = typer.Option(None, "--serve-seconds", min=0.0, metavar="S",
                                                  help="Serve for at most S seconds (default: until Ctrl+C)."),
):
    """Serve a saved Rerun recording in the web viewer and print its URL (no display needed;
    with one, `rerun FILE.rrd` opens the native viewer)."""
    from trackagent.files import missing_file

    what = missing_file(recording)
    if what:
        raise typer.BadParameter(f"{recording} {what}: give a recording written by --save FILE.rrd",
                                 param_hint="FILE.rrd")
    if recording.suffix.lower() != ".rrd":
        raise typer.BadParameter(f"{recording} is not an .rrd file: give a Rerun recording (--save FILE.rrd)",
                                 param_hint="FILE.rrd")
    from trackagent.viewers.serve import WebServer, check_recording

    check_recording(recording)
    cfg = serve_config(bind)
    server = WebServer(cfg, memory_limit="75%", recordings=(recording.resolve(),))  # all of it, not the last 1 GiB
    try:
        limit = f" for {serve_seconds:g} s" if serve_seconds is not None else ""
        try:
            console.print(f"serving {recording} in the web viewer at [bold]{cfg.url}[/]{limit}; press Ctrl+C to stop",
                          highlight=False, soft_wrap=True)
            server.wait(serve_seconds)
        except KeyboardInterrupt:  # Ctrl+C between that line and the wait (a busy machine): the same stop
            pass
    finally:
        server.stop()
    console.print("web viewer stopped", highlight=False)
