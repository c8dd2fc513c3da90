"""EGL renderer: metric depth against analytic scenes, OpenCV-aligned masks, occlusion in one
pass, any resolution. Skips cleanly without headless OpenGL (conftest's fixture)."""

import numpy as np
import pytest
import trimesh

from trackagent.geometry import (
    make_transform,
    project_points,
    rotation_from_axis_angle,
    transform_points,
)

QUAD_V = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
QUAD_F = np.array([[0, 1, 2], [0, 2, 3]])


def intrinsics(w: int, h: int, f: float) -> np.ndarray:
    """Off-centre principal point and fx != fy, so any axis / half-pixel slip shows."""
    return np.array([[f, 0.0, 0.47 * w], [0.0, 1.03 * f, 0.53 * h], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def renderer(egl_renderer_cls):
    r = egl_renderer_cls(160, 120)
    r.add_mesh("quad", QUAD_V, QUAD_F)
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    r.add_mesh("box", box.vertices, box.faces)
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    r.add_mesh("sphere", sphere.vertices, sphere.faces)
    yield r
    r.release()


def test_fronto_plane_depth_is_metric(renderer):
    renderer.resize(160, 120)
    out = renderer.render(intrinsics(160, 120, 150.0), [("quad", make_transform(np.eye(3), [0, 0, 0.8]))])
    assert out.depth.shape == (120, 160) and out.depth.dtype == np.float32
    assert out.instance.dtype == np.int16
    np.testing.assert_allclose(out.depth, 0.8, atol=1e-6)
    assert (out.instance == 0).all()


def test_tilted_plane_depth_and_incidence(renderer):
    renderer.resize(160, 120)
    K = intrinsics(160, 120, 150.0)
    R = rotation_from_axis_angle([np.deg2rad(40.0), np.deg2rad(-20.0), 0.0])
    T = make_transform(R, [0.02, -0.01, 1.0])
    out = renderer.render(K, [("quad", T)], incidence=True)
    n, d = R[:, 2], R[:, 2] @ T[:3, 3]  # plane: n . p = d
    v, u = np.mgrid[0:120:7, 0:160:9]
    ray = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], -1)
    hit = out.instance[v, u] == 0  # the quad is 2 m wide: a corner of the view misses it
    assert hit.mean() > 0.9
    z = d / (ray @ n)
    np.testing.assert_allclose(out.depth[v, u][hit], z[hit], rtol=1e-5)
    cos = np.abs(ray @ n) / np.linalg.norm(ray, axis=-1)
    np.testing.assert_allclose(out.incidence[v, u][hit], cos[hit], atol=2e-3)
    assert (out.incidence[v, u][~hit] == 1.0).all() and (out.depth[v, u][~hit] == 0).all()


def test_sphere_and_box_depth_at_centre_pixel(renderer):
    renderer.resize(160, 120)
    K = intrinsics(160, 120, 150.0)
    # Put the object centre on the ray through pixel (80, 60).
    ray = np.array([(80 - K[0, 2]) / K[0, 0], (60 - K[1, 2]) / K[1, 1], 1.0])
    for key, front in (("sphere", 0.1), ("box", 0.05)):
        out = renderer.render(K, [(key, make_transform(np.eye(3), ray * 1.0))])
        expected = 1.0 - (front if key == "box" else 0.1 / np.linalg.norm(ray) * 1.0)
        assert out.depth[60, 80] == pytest.approx(expected, abs=5e-4)
        assert out.depth[0, 0] == 0.0 and out.instance[0, 0] == -1


@pytest.mark.parametrize("size", [(64, 48), (200, 100), (160, 120)])
def test_mask_bounds_match_opencv_projection(renderer, size):
    w, h = size
    renderer.resize(w, h)
    assert (renderer.width, renderer.height) == (w, h)
    K = intrinsics(w, h, 1.1 * w)
    T = make_transform(rotation_from_axis_angle([0.3, 0.7, 0.2]), [0.01, 0.015, 0.9])
    out = renderer.render(K, [("box", T)])
    assert out.depth.shape == (h, w)
    corners = trimesh.creation.box(extents=(0.1, 0.1, 0.1)).vertices
    uv = project_points(transform_points(T, corners), K)
    vs, us = np.nonzero(out.instance == 0)
    # Pixel centres (integers) inside the projected hull: bounds agree within one pixel.
    assert abs(us.min() - np.ceil(uv[:, 0].min())) <= 1 and abs(us.max() - np.floor(uv[:, 0].max())) <= 1
    assert abs(vs.min() - np.ceil(uv[:, 1].min())) <= 1 and abs(vs.max() - np.floor(uv[:, 1].max())) <= 1


def test_occlusion_between_objects_in_one_pass(renderer):
    renderer.resize(160, 120)
    K = intrinsics(160, 120, 150.0)
    near = make_transform(np.eye(3), [-0.03, 0.0, 0.7])
    far = make_transform(np.eye(3), [0.03, 0.0, 0.9])
    a = renderer.render(K, [("box", near), ("box", far)])
    b = renderer.render(K, [("box", far), ("box", near)])
    np.testing.assert_array_equal(a.depth, b.depth)
    both = a.instance >= 0
    np.testing.assert_array_equal(np.where(both, 1 - a.instance, -1), b.instance)
    # The near box hides part of the far box; where it is, depth is the near front face.
    alone = renderer.render(K, [("box", far)])
    hidden = (alone.instance == 0) & (a.instance == 0)
    assert hidden.sum() > 50
    np.testing.assert_allclose(a.depth[a.instance == 0], 0.65, atol=1e-5)
    np.testing.assert_allclose(a.depth[a.instance == 1], 0.85, atol=1e-5)


def test_pixel_counts_equal_alone_silhouettes(renderer):
    renderer.resize(160, 120)
    K = intrinsics(160, 120, 150.0)
    poses = [("box", make_transform(np.eye(3), [-0.03, 0.0, 0.7])),
             ("sphere", make_transform(np.eye(3), [0.03, 0.01, 0.9])),
             ("box", make_transform(np.eye(3), [5.0, 0.0, 1.0]))]  # outside the image
    counts = renderer.pixel_counts(K, poses)
    expected = [int((renderer.render(K, [p]).instance == 0).sum()) for p in poses]
    assert counts.tolist() == expected and expected[2] == 0 and expected[0] > 0


def test_bad_input_errors(egl_renderer_cls):
    r = egl_renderer_cls(32, 24)
    with pytest.raises(KeyError, match="add_mesh"):
        r.render(np.eye(3), [("missing", np.eye(4))])
    with pytest.raises(ValueError, match="vertices"):
        r.add_mesh("bad", np.zeros((4, 2)), QUAD_F)
    with pytest.raises(ValueError, match="out of range"):
        r.add_mesh("bad", QUAD_V, QUAD_F + 5)
    r.release()
    with pytest.raises(RuntimeError, match="released"):
        r.render(np.eye(3), [])


def test_egl_unavailable_is_one_clear_line(monkeypatch):
    import moderngl

    from trackagent import render

    def fail(*args, **kwargs):
        raise RuntimeError("eglGetDisplay failed")

    monkeypatch.setattr(render, "_CONTEXT", None)
    monkeypatch.setattr(moderngl, "create_standalone_context", fail)
    with pytest.raises(render.EGLUnavailableError) as info:
        render.Renderer(8, 8)
    msg = str(info.value)
    assert "\n" not in msg and "libegl1" in msg and "README" in msg


def test_boxes_hold_the_masks_and_the_cropped_render_equals_the_full_one(renderer):
    """``render`` clears, draws and reads only the union of the poses' pixel boxes: each
    instance lies inside its box, and the images equal a render of the whole framebuffer
    (forced by adding an off-screen pose that reaches the near plane: its box is the image)."""
    renderer.resize(160, 120)
    K = intrinsics(160, 120, 150.0)
    rng = np.random.default_rng(5)
    near_offscreen = ("box", make_transform(np.eye(3), [3.0, 0.0, 0.06]))
    for trial in range(40):
        poses = []
        for _ in range(int(rng.integers(1, 4))):
            z = rng.uniform(0.2, 1.5)
            R = rotation_from_axis_angle(rng.normal(size=3))
            poses.append((["box", "sphere"][trial % 2], make_transform(R, [rng.uniform(-0.8, 0.8) * z,
                                                                          rng.uniform(-0.6, 0.6) * z, z])))
        out = renderer.render(K, poses, incidence=True)
        full = renderer.render(K, poses + [near_offscreen], incidence=True)
        assert tuple(full.boxes[-1]) == (0, 0, 160, 120) and not (full.instance == len(poses)).any()
        np.testing.assert_array_equal(out.depth, full.depth)
        np.testing.assert_array_equal(out.instance, full.instance)
        np.testing.assert_array_equal(out.incidence, full.incidence)
        for i, (u0, v0, u1, v1) in enumerate(out.boxes):
            inside = np.zeros(out.instance.shape, dtype=bool)
            inside[v0:v1, u0:u1] = True
            assert not ((out.instance == i) & ~inside).any()
            assert u0 <= u1 and v0 <= v1 and u1 <= 160 and v1 <= 120
    out = renderer.render(K, [("box", make_transform(np.eye(3), [5.0, 0, 0.7]))])  # outside the image
    assert out.boxes.tolist() == [[0, 0, 0, 0]] and (out.instance == -1).all() and (out.depth == 0).all()


def _random_poses(rng, names, lateral: float, depth: tuple[float, float]) -> list:
    """``(name, cam_from_model)`` per name: a random rotation, x and y within ``lateral`` m
    (y 2/3 of it), z within ``depth``."""
    return [(name, make_transform(rotation_from_axis_angle(rng.normal(size=3)),
                                  [rng.uniform(-lateral, lateral), rng.uniform(-lateral, lateral) * 2 / 3,
                                   rng.uniform(*depth)])) for name in names]


def test_masks_without_incidence_equal_those_with_it(renderer):
    """The loop's program (no incidence output, no screen-space derivatives, closed meshes'
    back faces culled) draws the same ids as the synthetic data's here (a silhouette pixel may
    differ in rare cases: ``render._cull_mode``), and the same depth except where a back face's
    fragment came out nearer than the front face's at a silhouette (float rounding): there the
    nearest front face's, which lies behind."""
    renderer.resize(160, 120)
    K = intrinsics(160, 120, 150.0)
    rng = np.random.default_rng(8)
    for _ in range(10):
        poses = _random_poses(rng, ("box", "sphere", "box"), 0.3, (0.4, 1.2))
        a, b = renderer.render(K, poses), renderer.render(K, poses, incidence=True)
        assert a.incidence is None and b.incidence is not None
        np.testing.assert_array_equal(a.instance, b.instance)
        assert (a.depth >= b.depth).all() and (a.depth == b.depth).mean() > 0.999


def test_boxes_from_hull_vertices_equal_boxes_from_every_vertex(egl_renderer_cls):
    """``add_mesh`` keeps only the convex hull's vertices for ``boxes``; the boxes are those of all
    the vertices (a non-convex mesh with many interior vertices, many poses)."""
    from trackagent.render import _extreme_vertices

    mesh = trimesh.creation.annulus(r_min=0.03, r_max=0.08, height=0.05, sections=64)
    v = np.concatenate([mesh.vertices, mesh.vertices * 0.5])  # the inner copy: never on the hull
    kept = _extreme_vertices(v)
    assert len(kept) < len(v)
    K = intrinsics(160, 120, 150.0)
    r = egl_renderer_cls(160, 120)
    try:
        r.add_mesh("hull", v, mesh.faces)
        r2 = egl_renderer_cls(160, 120)
        try:
            r2.add_mesh("all", v, mesh.faces)
            r2._vertices["all"] = v  # every vertex, as before the hull
            rng = np.random.default_rng(9)
            for _ in range(50):
                T = make_transform(rotation_from_axis_angle(rng.normal(size=3)),
                                   [rng.uniform(-0.5, 0.5), rng.uniform(-0.4, 0.4), rng.uniform(0.2, 1.0)])
                np.testing.assert_array_equal(r.boxes(K, [("hull", T)]), r2.boxes(K, [("all", T)]))
        finally:
            r2.release()
    finally:
        r.release()


def test_cull_mode_only_for_closed_consistent_meshes():
    """Back faces are skipped (masks only) for a closed mesh wound counter-clockwise outside,
    front faces for one wound the other way; an open mesh or closed parts wound both ways: none."""
    from trackagent.render import _cull_mode

    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    assert _cull_mode(box.vertices, box.faces) == "back"
    assert _cull_mode(box.vertices, box.faces[:, ::-1]) == "front"
    assert _cull_mode(QUAD_V, QUAD_F) is None
    holed = box.faces[1:]
    assert _cull_mode(box.vertices, holed) is None
    both = np.concatenate([box.faces, box.faces[:, ::-1] + len(box.vertices)])
    assert _cull_mode(np.concatenate([box.vertices, box.vertices * 2]), both) is None


def test_culled_masks_of_closed_meshes_equal_the_unculled(egl_renderer_cls):
    """A closed mesh's masks with its back (or, wound inward, front) faces culled are those of
    the same mesh drawn whole (the synthetic data's program never culls), objects occluding
    each other included; a quad seen from behind is still drawn."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    torus = trimesh.creation.torus(major_radius=0.05, minor_radius=0.02)
    K = intrinsics(160, 120, 150.0)
    r = egl_renderer_cls(160, 120)
    try:
        r.add_mesh("torus", torus.vertices, torus.faces)
        r.add_mesh("inward", sphere.vertices, sphere.faces[:, ::-1])
        r.add_mesh("quad", QUAD_V * 0.05, QUAD_F)
        assert (r._cull["torus"], r._cull["inward"], r._cull["quad"]) == ("back", "front", None)
        rng = np.random.default_rng(12)
        for _ in range(20):
            poses = _random_poses(rng, ("torus", "inward", "torus"), 0.1, (0.3, 0.6))
            culled, whole = r.render(K, poses), r.render(K, poses, incidence=True)
            np.testing.assert_array_equal(culled.instance, whole.instance)
        behind = make_transform(rotation_from_axis_angle([0.0, np.pi, 0.0]), [0, 0, 0.5])
        assert (r.render(K, [("quad", behind)]).instance == 0).sum() > 100
    finally:
        r.release()


def test_submitted_pass_reads_back_what_render_draws_even_when_drawn_over(renderer):
    """``submit(...).result()`` is ``render``; a pass the renderer made between a submit and its
    read (another render, pixel counts) draws over it, and the read then draws it again."""
    K = intrinsics(160, 120, 150.0)
    a = [("box", make_transform(rotation_from_axis_angle([0.2, 0.4, 0.1]), [0.01, 0.0, 0.5])),
         ("sphere", make_transform(np.eye(3), [-0.08, 0.02, 0.7]))]
    b = [("box", make_transform(np.eye(3), [0.05, 0.03, 0.4]))]
    want = renderer.render(K, a)
    pending = renderer.submit(K, a)
    assert pending.matches(K, a) and not pending.matches(K, b) and not pending.matches(K * 1.01, a)
    moved = [(k, T.copy()) for k, T in a]
    moved[1][1][0, 3] += 1e-9
    assert not pending.matches(K, moved)
    got = pending.result()
    assert pending.result() is got  # read once
    for x, y in ((got.depth, want.depth), (got.instance, want.instance), (got.boxes, want.boxes)):
        assert np.array_equal(x, y)
    for between in (lambda: renderer.render(K, b), lambda: renderer.pixel_counts(K, b)):
        pending = renderer.submit(K, a)
        between()
        got = pending.result()
        assert np.array_equal(got.depth, want.depth) and np.array_equal(got.instance, want.instance)
    # a pass whose poses all miss the image reads back background, as render's
    away = [("box", make_transform(np.eye(3), [5.0, 0.0, 0.5]))]
    empty = renderer.submit(K, away).result()
    assert (empty.instance == -1).all() and (empty.depth == 0).all()
