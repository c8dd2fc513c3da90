"""Shared fixtures: tiny meshes, EGL availability, the shared/ reference data location."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import trimesh

from trackagent.data.frame import CameraInfo, Frame, ObjectAnnotation
from trackagent.geometry import make_transform, rotation_from_axis_angle

SHARED = Path(__file__).resolve().parents[2] / "shared"
SHARED_YCBV = SHARED / "data" / "ycbv"


@pytest.fixture
def shared_ycbv() -> Path:
    """../shared/data/ycbv, or a clean skip when absent."""
    if not SHARED_YCBV.is_dir():
        pytest.skip("../shared/data/ycbv is not present")
    return SHARED_YCBV


@pytest.fixture(scope="session")
def egl_renderer_cls():
    """The Renderer class, or a skip when headless OpenGL is unavailable."""
    from trackagent.render import EGLUnavailableError, Renderer

    try:
        Renderer(8, 8)
    except EGLUnavailableError as exc:
        pytest.skip(str(exc))
    return Renderer


def box_model(obj_id: int = 1, extents=(0.08, 0.06, 0.1), symmetric: bool = False):
    """A box ObjectModel centred at its origin (metres)."""
    from trackagent.data.objects import _make_model

    mesh = trimesh.creation.box(extents=extents)
    return _make_model(obj_id, f"box{obj_id}", np.asarray(mesh.vertices), np.asarray(mesh.faces), symmetric)


W, H = 160, 120
K = np.array([[267.0, 0, 79.5], [0, 267.0, 59.5], [0, 0, 1]])


@pytest.fixture(scope="session")
def moving_box(egl_renderer_cls):
    """Ground-truth poses and rendered depth of 12 frames: the box slides and turns."""
    model = box_model(1)
    wall = trimesh.creation.box(extents=(2.0, 2.0, 0.01))
    r = egl_renderer_cls(W, H)
    r.add_mesh("box", model.vertices, model.faces)
    r.add_mesh("wall", np.asarray(wall.vertices), np.asarray(wall.faces))
    wall_pose = make_transform(np.eye(3), [0, 0, 1.0])
    poses, depths = [], []
    for i in range(12):
        R = rotation_from_axis_angle([0.3 + 0.02 * i, 0.5, 0.1 * i])
        T = make_transform(R, [-0.03 + 0.004 * i, 0.01, 0.7 + 0.002 * i])
        out = r.render(K, [("box", T), ("wall", wall_pose)])
        poses.append(T)
        depths.append(out.depth)
    return model, poses, depths


def frames_of(poses, depths, edit=None):
    for i, (T, d) in enumerate(zip(poses, depths)):
        d = d.copy()
        if edit:
            d = edit(i, d)
        yield Frame(0, i + 1, CameraInfo(K, 0.1), d, (ObjectAnnotation(1, T),))


def write_synth_bop(root: Path, frames: int, width: int, height: int) -> list[int]:
    """A rendered synthetic scene 48 written as a BOP folder at ``root`` (depth, GT, visible
    masks: the layout of real_dev); returns its object ids."""
    from trackagent.data.bop import write_scene
    from trackagent.data.synth import SynthConfig
    from trackagent.data.synth.scenes import synth_scene_frames

    obj_ids, rendered = synth_scene_frames(SynthConfig(split="test", scenes=(48,), frames=frames, width=width,
                                                       height=height), 48)
    write_scene(root / "test" / "000048", list(rendered))
    return obj_ids


@pytest.fixture(scope="session")
def train_scene_cache(tmp_path_factory, egl_renderer_cls) -> Path:
    """One training-scene cache (``train(..., cache_dir=...)``) for the session: the tiny
    training runs of test_train, test_train_distributed and test_train_real_depth use the same
    scenes (ids, seed, frames), so the first renders them and the others read them (rendering
    them took ~26 s per test on the loaded 2-core dev machine)."""
    return tmp_path_factory.mktemp("train_scenes")


@pytest.fixture(scope="session")
def ray_local():
    """A local Ray instance (2 CPUs) shared by the tests, or a skip when Ray is not installed."""
    ray = pytest.importorskip("ray")
    if not ray.is_initialized():
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="session")
def box_sources(moving_box, tmp_path_factory):
    """The moving box as a user would bring it: ``box.ply`` (mm), a depth folder ``folder/``,
    a ROS 2 bag ``bag/`` (MCAP), a ROS 1 ``bag.bag`` and the first pose ``init.json``.
    Returns (root, model, poses, depths)."""
    import json

    from trackagent.data.sources.folder import write_depth_folder
    from trackagent.data.sources.rosbag import write_depth_bag

    model, poses, depths = moving_box
    root = tmp_path_factory.mktemp("own")
    trimesh.Trimesh(model.vertices * 1000, model.faces, process=False).export(root / "box.ply")
    write_depth_folder(root / "folder", depths, K)
    write_depth_bag(root / "bag", depths, K, fmt="mcap")
    write_depth_bag(root / "bag.bag", depths, K, fmt="ros1")
    (root / "init.json").write_text(json.dumps(poses[0].tolist()))
    return root, model, poses, depths


def _install_has_bytecode() -> bool:
    """torch's package bytecode is next to its source (the install was byte-compiled)."""
    import importlib.util

    spec = importlib.util.find_spec("torch")
    return bool(spec and spec.origin and os.path.exists(importlib.util.cache_from_source(spec.origin)))


@pytest.fixture(scope="session", autouse=True)
def _child_bytecode_cache(tmp_path_factory):
    """Child processes (spawned training ranks, CLI probes, workers) share one bytecode cache
    in the session's temporary folder when the environment forbids writing one
    (``PYTHONDONTWRITEBYTECODE``, as on the dev machine, whose venv holds no .pyc): otherwise
    every child compiles torch's sources again (``import torch, torch._dynamo``: 26-28 s
    there against 8 s with the cache). Nothing is written into the source or install tree.
    Under pytest-xdist the workers share the one cache of the run (its common temporary
    folder; CPython writes each .pyc atomically).

    Where the install already holds bytecode (``scripts/setup.sh`` compiles what the commands
    import, as on CI), no prefix is set: a prefix hides that bytecode, and every run's first
    children compiled torch again (the distributed-training test: 76 s against 41 s outside
    pytest, measured on a fresh CI clone)."""
    if (not os.environ.get("PYTHONDONTWRITEBYTECODE") or os.environ.get("PYTHONPYCACHEPREFIX")
            or _install_has_bytecode()):
        yield
        return
    if os.environ.get("PYTEST_XDIST_WORKER"):
        cache = tmp_path_factory.getbasetemp().parent / "pycache"
        cache.mkdir(exist_ok=True)
    else:
        cache = tmp_path_factory.mktemp("pycache")
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("PYTHONDONTWRITEBYTECODE")
        mp.setenv("PYTHONPYCACHEPREFIX", str(cache))
        yield


@pytest.fixture(scope="session", autouse=True)
def _session_data_root(tmp_path_factory):
    """Session fixtures too never write named datasets into the real per-user cache. The
    arrays derived from meshes (``TRACKAGENT_CACHE``: decimated meshes, surface grids,
    symmetries; each file a pure function of its name's hash) go to one folder of the run,
    shared by the xdist workers and every child process, never the user's: built once per run,
    not once per test (a 96^3 grid took ~2.3 s per object here)."""
    base = tmp_path_factory.getbasetemp()
    derived = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "derived_cache"
    derived.mkdir(exist_ok=True)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("TRACKAGENT_DATA", str(tmp_path_factory.mktemp("session_data")))
        mp.setenv("TRACKAGENT_CACHE", str(derived))
        yield


@pytest.fixture(scope="session")
def synth_tiny(tmp_path_factory, egl_renderer_cls) -> Path:
    """Synthetic scenes 48 and 49, 8 frames each, made by the CLI (``trackagent load``) once per
    session: the end-to-end CLI tests of several modules read it and never write into it
    (a test that breaks a dataset copies it first)."""
    from trackagent.cli.main import app
    from typer.testing import CliRunner

    root = tmp_path_factory.mktemp("data") / "tiny"
    res = CliRunner().invoke(app, ["load", "ycbv-synth", "--out", str(root), "--scenes", "48,49",
                                   "--scene-frames", "8"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert "000048" in res.output and "000049" in res.output
    return root


@pytest.fixture(autouse=True)
def _isolated_cwd(tmp_path_factory, monkeypatch):
    """Every test runs in an empty working directory with its own empty data root
    (``TRACKAGENT_DATA=<cwd>/data``): default outputs (``runs/...``) and named datasets never
    touch, or depend on, the checkout (e.g. after ``make demo``) or the user's
    ``~/.cache/trackagent``; subprocesses inherit both."""
    cwd = tmp_path_factory.mktemp("cwd")
    monkeypatch.chdir(cwd)
    monkeypatch.setenv("TRACKAGENT_DATA", str(cwd / "data"))


def solve_batch(B=3, N=48, seed=0):
    """A tiny batch: B box segments (with noise and a few outliers) slightly misaligned against
    an exact cloud target and a surface-grid target of two boxes."""
    import torch

    from trackagent.agent.actions import euler_to_matrix
    from trackagent.agent.geo import GridTarget, surface_grid
    from trackagent.data.objects import model_point_normals

    rng = np.random.default_rng(seed)
    models = [box_model(1), box_model(2, extents=(0.05, 0.09, 0.07))]
    clouds, grids = [], []
    for m in models:
        pts = (m.points - m.center) / (m.diameter / 2)
        normals = model_point_normals(m)
        clouds.append(np.c_[pts, normals][rng.choice(len(pts), 96)])
        grids.append(surface_grid(pts, normals, 16))
    slots = np.arange(B) % 2
    src = []
    for b in range(B):
        p = clouds[slots[b]][rng.choice(96, N), :3] + rng.normal(scale=0.005, size=(N, 3))
        p[:4] += rng.normal(scale=0.3, size=(4, 3))  # outliers
        R = euler_to_matrix(torch.as_tensor(rng.normal(scale=0.03, size=(1, 3)), dtype=torch.float32))[0].numpy()
        src.append(p @ R.T + rng.normal(scale=0.02, size=3))
    src = torch.as_tensor(np.stack(src), dtype=torch.float32)
    exact = torch.as_tensor(np.stack([clouds[s] for s in slots]), dtype=torch.float32)
    stack = torch.as_tensor(np.stack(grids))
    grid = GridTarget(stack, torch.as_tensor(slots))
    flat = GridTarget(stack, torch.as_tensor(slots), stack.reshape(-1, 6).float().contiguous())
    weights = torch.as_tensor(rng.uniform(size=(B, N)) > 0.2, dtype=torch.float32)
    return src, exact, grid, flat, weights


def read_rrd(path):
    """{entity_path: {column: [values...]}} of a recording (static and temporal rows)."""
    import rerun as rr  # local: only the tests that read recordings pay for it

    out: dict = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        rb = chunk.to_record_batch()
        cols = out.setdefault(chunk.entity_path, {})
        for name in rb.schema.names:
            if name in ("log_time", "rerun.controls.RowId"):
                continue
            cols.setdefault(name, []).extend(rb.column(name).to_pylist())
    return out


def invoke(*args, catch: bool = True, **env):
    """``trackagent ARGS...`` in this process (typer's CliRunner), with the environment variables
    ``env`` set for it; ``catch=False`` lets an unexpected exception propagate with its traceback."""
    from trackagent.cli.main import app
    from typer.testing import CliRunner

    return CliRunner().invoke(app, [str(a) for a in args], env={k: str(v) for k, v in env.items()} or None,
                              catch_exceptions=catch)


def one_error_line(res, *needles, code: int = 1):
    """Exit ``code``, no traceback, and (for exit 1) exactly one ``error:`` line, whose text (with
    its wrapped continuation lines) holds every one of ``needles``; ``warning:`` lines aside."""
    assert res.exit_code == code, res.output
    assert "Traceback" not in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    lines = [ln for ln in res.output.splitlines() if ln.strip() and not ln.startswith("warning:")]
    if code == 1:
        errors = [i for i, ln in enumerate(lines) if ln.startswith("error:")]
        assert len(errors) == 1, res.output
        text = " ".join(" ".join(lines[errors[0]:]).split())
        for n in needles:
            assert n in text, res.output


@pytest.fixture(scope="module")
def tiny(synth_tiny):
    """Synthetic scenes 48 and 49, 8 frames each, made by the CLI (``synth_tiny``, shared)."""
    return synth_tiny
