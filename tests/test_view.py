"""``trackagent view FILE.rrd``: a saved recording served in the web viewer, headless, on
loopback; bad files refused before anything starts."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import urllib.request

import pytest
import rerun as rr

from trackagent.viewers.serve import free_port
from conftest import invoke



@pytest.fixture
def recording(tmp_path):
    path = tmp_path / "tiny.rrd"
    rec = rr.RecordingStream("trackagent-test", recording_id="tiny")
    rec.save(str(path))
    rec.set_time("frame", sequence=0)
    rec.log("points", rr.Points3D([[0, 0, 0], [0.1, 0.1, 0.1]]))
    rec.flush()
    rec.disconnect()
    return path


@pytest.fixture
def ports(monkeypatch):
    web = free_port("127.0.0.1", 19190)
    grpc = free_port("127.0.0.1", 19976, avoid=(web,))
    monkeypatch.setenv("TRACKAGENT_WEB_PORT", str(web))
    monkeypatch.setenv("TRACKAGENT_GRPC_PORT", str(grpc))
    return web, grpc


def test_view_refuses_what_is_not_a_recording(tmp_path):
    (tmp_path / "notes.txt").write_text("x")
    for path, needle in ((tmp_path / "missing.rrd", "missing.rrd not found"),
                         (tmp_path, "is a directory"),
                         (tmp_path / "notes.txt", "notes.txt is not an .rrd file")):
        res = invoke("view", path)
        assert res.exit_code == 2 and needle in " ".join(res.output.split()), res.output
    (tmp_path / "junk.rrd").write_bytes(b"not a recording")
    res = invoke("view", tmp_path / "junk.rrd")
    assert res.exit_code == 1, res.output
    assert "junk.rrd is not a readable Rerun recording" in " ".join(res.output.split())


def test_view_serves_for_the_seconds_given_on_loopback(recording, ports):
    web, grpc = ports
    res = invoke("view", recording, "--serve-seconds", "1")
    assert res.exit_code == 0, res.output
    assert f"http://127.0.0.1:{web}/?url=rerun+http://127.0.0.1:{grpc}/proxy" in res.output
    assert "web viewer stopped" in res.output
    assert free_port("127.0.0.1", web) == web and free_port("127.0.0.1", grpc) == grpc  # stopped


@pytest.mark.slow  # starts processes or trains
def test_view_serves_the_web_viewer_until_ctrl_c(recording, ports):
    """A real process: the printed URL answers over HTTP while it serves; SIGINT stops it
    (exit 0, the ports free again)."""
    web, grpc = ports
    proc = subprocess.Popen([sys.executable, "-m", "trackagent.cli.main", "view", str(recording)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    seen = []
    for line in proc.stderr:  # blocks until the serving line (or the end of a failed start)
        seen.append(line)
        if "serving" in line:
            break
    assert proc.poll() is None, "".join(seen)
    url = re.search(r"http://\S+", "".join(seen)).group(0)
    with urllib.request.urlopen(url.split("?")[0], timeout=30) as page:
        assert page.status == 200
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "web viewer stopped" in err and "Traceback" not in err
    assert free_port("127.0.0.1", web) == web and free_port("127.0.0.1", grpc) == grpc
