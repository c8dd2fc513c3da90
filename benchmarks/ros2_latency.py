"""End-to-end latency and throughput of ``trackagent node`` (the ROS 2 extra), beside ``trackagent
bench``'s per-frame time of the same scene.

For each object count N, the bench's synthetic scene (``trackagent.eval.bench.bench_scene``: N
YCB-V objects, rendered) is written as a depth folder; ``trackagent play`` publishes it (wall-clock
header stamps) and ``trackagent node`` tracks it from the first frame's ground truth, each in a
process of its own; this process listens to the poses. Two passes per N:

- **latency**, played at the camera's rate (``--hz``, 30): header stamp -> the frame's last object
  pose received here (the image's transport, the tracking, the pose's transport), and the node's own
  receive -> publish time;
- **throughput**, played faster than the node tracks (``--fast-hz``, 200): frames tracked per second of
  playback, and the share the node dropped (it always tracks the newest frame).

Then ``run_bench`` on the same scene (in this process, no ROS) for the loop's own ms per frame.

    python benchmarks/ros2_latency.py --objects 1,5 --frames 150 --out docs/ros2_latency.json

Discovery stays on this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) on its own domain id.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ENV = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_LOCALHOST_ONLY": "1",
       "ROS_DOMAIN_ID": str(90 + os.getpid() % 10), "OMP_NUM_THREADS": "1"}
CLI = [sys.executable, "-c", "from trackagent.cli.main import run; run()"]


def write_scene(n: int, frames: int, root: Path) -> list[int]:
    """The bench scene with ``n`` objects as ``root/folder`` (16-bit mm) + ``root/init.json``."""
    from trackagent.data.sources.folder import write_depth_folder
    from trackagent.eval.bench import bench_scene

    obj_ids, scene = bench_scene(n, frames, 0)
    write_depth_folder(root / "folder", [f.depth for f in scene], scene[0].K)
    first = {str(a.obj_id): a.cam_from_model.tolist() for a in scene[0].gt}
    (root / "init.json").write_text(json.dumps(first))
    return obj_ids


class Listener:
    """Receipt times and stamps of every object's poses."""

    def __init__(self, names: list[str]):
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile
        from rclpy.signals import SignalHandlerOptions

        os.environ.update({k: ENV[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY", "ROS_DOMAIN_ID")})
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("bench_listener", context=self.ctx)
        self.heard: dict[str, list[tuple[float, float]]] = {n: [] for n in names}
        for n in names:
            self.node.create_subscription(PoseStamped, f"/trackagent/{n}/pose",
                                          lambda m, n=n: self.heard[n].append(
                                              (time.time(), m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec)),
                                          QoSProfile(depth=1000))
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.th = threading.Thread(target=self.ex.spin, daemon=True)
        self.th.start()

    def reset(self) -> None:
        for v in self.heard.values():
            v.clear()

    def close(self) -> None:
        self.ex.shutdown(timeout_sec=2)
        self.th.join(5)
        self.node.destroy_node()
        self.ctx.try_shutdown()


def one_pass(root: Path, obj_ids: list[int], hz: float, tracker: str, listener: Listener, frames: int) -> dict:
    summary = root / f"node_{hz:g}.json"
    log = open(root / f"node_{hz:g}.log", "w")
    node = subprocess.Popen(CLI + ["node", *sum((["--model", str(o)] for o in obj_ids), []), "--tracker", tracker,
                                   "--init-pose", str(root / "init.json"), "--summary-out", str(summary),
                                   "--idle-exit", "3", "--overwrite"], env=ENV, stdout=log, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 300
    while "Ctrl-C stops" not in (root / f"node_{hz:g}.log").read_text():
        if node.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError((root / f"node_{hz:g}.log").read_text())
        time.sleep(0.1)
    listener.reset()
    play = subprocess.run(CLI + ["play", str(root / "folder"), "--rate", str(hz), "--wait", "60"], env=ENV,
                          capture_output=True, text=True, timeout=600)
    if play.returncode != 0:
        raise RuntimeError(play.stdout + play.stderr)
    node.wait(timeout=120)
    s = json.loads(summary.read_text())
    by_stamp: dict[float, float] = {}
    for rows in listener.heard.values():  # a frame's latency: until its last object's pose arrived
        for got, stamp in rows:
            by_stamp[stamp] = max(by_stamp.get(stamp, 0.0), got - stamp)
    lat = 1000 * np.array(sorted(by_stamp.values()))
    said = play.stdout + play.stderr  # "published N frames of ... in S s (R Hz)"
    if " in " not in said:
        raise RuntimeError(f"trackagent play said: {said}")
    playback = float(said.rsplit(" in ", 1)[-1].split(" s")[0])
    return {"hz": hz, "frames": frames, "received": s["received"], "tracked": s["tracked"], "dropped": s["dropped"],
            "playback_s": playback, "tracked_per_s": s["tracked"] / playback,
            "stamp_to_pose_ms_median": float(np.median(lat)) if lat.size else None,
            "stamp_to_pose_ms_p95": float(np.percentile(lat, 95)) if lat.size else None,
            "node_receive_to_publish_ms_median": s["latency_ms_median"],
            "node_receive_to_publish_ms_p95": s["latency_ms_p95"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", default="1,5")
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--hz", type=float, default=30.0)
    ap.add_argument("--fast-hz", type=float, default=200.0)
    ap.add_argument("--tracker", default="trackagent")
    ap.add_argument("--out", type=Path, default=Path("docs/ros2_latency.json"))
    args = ap.parse_args()
    from trackagent.eval.bench import BenchConfig, device_name, run_bench
    from trackagent.ros2.names import object_names
    from trackagent.data.objects import ycbv_table
    from trackagent.run.registry import make_updater
    from trackagent.runtime import git_revision

    counts = [int(x) for x in args.objects.split(",")]
    result = {"device": device_name("cpu"), "commit": git_revision(), "tracker": args.tracker, "threads": 1,
              "date": time.strftime("%Y-%m-%d"), "objects": {}}
    table = ycbv_table()
    with tempfile.TemporaryDirectory() as tmp:
        for n in counts:
            root = Path(tmp) / f"n{n}"
            root.mkdir()
            obj_ids = write_scene(n, args.frames, root)
            names = list(object_names({o: table[o]["name"] for o in obj_ids}).values())
            listener = Listener(names)
            try:
                live = one_pass(root, obj_ids, args.hz, args.tracker, listener, args.frames)
                fast = one_pass(root, obj_ids, args.fast_hz, args.tracker, listener, args.frames)
            finally:
                listener.close()
            bench = run_bench(BenchConfig(objects=(n,), frames=40, threads=1), lambda: make_updater(args.tracker))
            result["objects"][str(n)] = {"at_camera_rate": live, "as_fast_as_played": fast,
                                         "bench_ms_per_frame": bench["objects"][str(n)]["ms_per_frame"]}
            print(json.dumps({n: result["objects"][str(n)]}, indent=1), flush=True)
    args.out.write_text(json.dumps(result, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
