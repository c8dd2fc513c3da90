"""Headless OpenGL renderer (moderngl + EGL): metric depth and instance masks in one pass.

All posed meshes of a call are drawn into one framebuffer with the depth test on, so
objects occlude each other as in the real image. Colour attachments read back: ``z_cam``
(R32F, metres along the optical axis, not the non-linear depth buffer), the instance index
+ 1 (R32I) and, on request, the incidence |cos| between surface normal and viewing ray
(R32F, from screen-space derivatives, i.e. per-triangle normals). An OpenCV ``K`` becomes
a GL projection with pixel centres at integer OpenCV coordinates, so masks line up with
``geometry.project_points``.

The rows of the framebuffer are laid out top-to-bottom (window y = OpenCV v + 0.5), which
mirrors the winding order (counter-clockwise model faces turn clockwise on screen). Face
culling is off, except for the masks of closed meshes (``render`` without incidence; see
``_cull_mode``); other meshes need not be closed or
consistently oriented anyway).

One GL context is created lazily per process and shared by every ``Renderer``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
from collections.abc import Hashable, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["EGLUnavailableError", "PendingRender", "RenderOutput", "Renderer", "gl_projection"]

log = logging.getLogger("trackagent")

_EGL_HINT = (
    "headless OpenGL (EGL) is unavailable: install the Debian packages libegl1 libgl1 "
    "libegl-mesa0 libgl1-mesa-dri libgbm1 (see README)"
)

_VERTEX_SHADER = """
#version 330
uniform mat4 mvp;
uniform mat4 mv;
in vec3 in_pos;
out vec3 v_pos;
void main() {
    vec4 p = vec4(in_pos, 1.0);
    v_pos = (mv * p).xyz;
    gl_Position = mvp * p;
}
"""

_FRAGMENT_SHADER = """
#version 330
uniform int instance;
in vec3 v_pos;
layout(location = 0) out float out_z;
layout(location = 1) out int out_instance;
#ifdef INCIDENCE
layout(location = 2) out float out_incidence;
#endif
void main() {
    out_z = v_pos.z;
    out_instance = instance;
#ifdef INCIDENCE
    vec3 n = cross(dFdx(v_pos), dFdy(v_pos));
    float len_n = length(n);
    out_incidence = len_n > 0.0 ? abs(dot(n, v_pos)) / (len_n * length(v_pos)) : 1.0;
#endif
}
"""
"""Two programs from it: with ``INCIDENCE`` defined (``render(..., incidence=True)``, the synthetic
data's noise model) and without, for the tracking loop's masks: the same depth and ids, with
no screen-space derivatives per pixel (5-10 % of a frame's render on llvmpipe)."""


def _fragment_shader(incidence: bool) -> str:
    head, rest = _FRAGMENT_SHADER.split("\n", 2)[1:]
    return f"{head}\n{'#define INCIDENCE' if incidence else ''}\n{rest}"



def _cull_mode(vertices: np.ndarray, faces: np.ndarray) -> str | None:
    """Which faces the masks may skip: ``"back"`` for a closed, consistently wound mesh with its
    faces counter-clockwise seen from outside (positive signed volume), ``"front"`` for one wound
    the other way, None for any other mesh (open, or inconsistent: every face may be seen).
    Every directed edge of a closed consistent mesh appears once and its reverse once; each
    connected part's signed volume must have the same sign. On a
    closed mesh the front faces cover the silhouette and a back face is never the nearest
    surface, so the masks are the same but for a rare pixel whose centre lies on a silhouette
    edge, which float rounding gives to the back face only (0 of 2.9 M mask pixels over 170
    renders of the 17 closed YCB-V meshes; one frame of the replica evaluation's ICP run); the
    depth differs where a back face's fragment rounded nearer. llvmpipe then sets up half the
    triangles (the mask render 25-30 % faster here)."""
    if len(faces) < 4:
        return None
    f = np.asarray(faces, dtype=np.int64)
    n = int(f.max()) + 1
    a, b = f.ravel(), f[:, [1, 2, 0]].ravel()
    edges = np.sort(a * n + b)
    if len(np.unique(edges)) != len(edges) or not np.array_equal(edges, np.sort(b * n + a)):
        return None
    from scipy.sparse import coo_matrix  # local: scipy.sparse only when a mesh is added
    from scipy.sparse.csgraph import connected_components

    v = np.asarray(vertices, dtype=np.float64)
    _, label = connected_components(coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n)), directed=False)
    volume = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]]))
    parts = np.bincount(label[f[:, 0]], weights=volume)[np.unique(label[f[:, 0]])]
    if (parts > 0).all():  # each closed part wound the same way: the sign of its volume
        return "back"
    return "front" if (parts < 0).all() else None


def _extreme_vertices(vertices: np.ndarray) -> np.ndarray:
    """The vertices of the convex hull of (V, 3) ``vertices`` (all of them when the hull is flat
    or there are few): a pinhole projection takes its extremes in u and v at hull vertices (seen
    from in front), so ``Renderer.boxes`` projects these only (of the 21 YCB-V meshes decimated
    to 4,000 faces for the masks: 8-55 % of the vertices, median 14 %)."""
    if len(vertices) < 64:
        return vertices
    from scipy.spatial import ConvexHull, QhullError  # local: scipy.spatial costs ~1 s to import

    try:
        return vertices[np.sort(ConvexHull(vertices).vertices)]
    except QhullError:  # flat or degenerate: no 3-D hull
        return vertices


def _gl_flush():
    """``glFlush`` of the current context (moderngl has none), looked up through EGL; a no-op
    where it cannot be found. llvmpipe rasterises the draws it has binned when a context
    flushes or reads back, so a flush after ``submit`` 's draws starts the raster at once,
    on llvmpipe's own threads."""
    global _FLUSH
    if _FLUSH is None:
        _FLUSH = lambda: None  # noqa: E731
        try:
            egl = ctypes.CDLL(ctypes.util.find_library("EGL") or "libEGL.so.1")
            egl.eglGetProcAddress.restype = ctypes.c_void_p
            egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
            address = egl.eglGetProcAddress(b"glFlush")
            if address:
                _FLUSH = ctypes.CFUNCTYPE(None)(address)
        except OSError as exc:
            log.debug("no glFlush through EGL: %r", exc)
    _FLUSH()


_FLUSH = None


class EGLUnavailableError(RuntimeError):
    """No headless OpenGL context could be created (missing EGL / Mesa libraries)."""


_CONTEXT = None


def _context():
    """The process-wide moderngl context, created on first use (EGL is slow to start)."""
    global _CONTEXT
    if _CONTEXT is None:
        try:
            import moderngl  # local: moderngl / EGL only when rendering (and possibly missing: EGLUnavailableError)

            _CONTEXT = moderngl.create_standalone_context(require=330, backend="egl")
        except Exception as exc:  # ImportError, missing libEGL, no device, ...
            log.debug("EGL context creation failed: %r", exc)
            raise EGLUnavailableError(_EGL_HINT) from None
        log.debug("OpenGL context: %s", _CONTEXT.info.get("GL_RENDERER"))
    return _CONTEXT


@dataclass(eq=False)
class RenderOutput:
    """What one render call produced."""

    depth: np.ndarray
    """(H, W) float32 metres along the optical axis (z_cam); 0 where nothing was drawn."""
    instance: np.ndarray
    """(H, W) int16 index into the ``poses`` list of the call; -1 = background."""
    incidence: np.ndarray | None = None
    """(H, W) float32 |cos| of the angle between surface normal and viewing ray (1 where
    nothing was drawn); only with ``render(..., incidence=True)``."""
    boxes: np.ndarray | None = None
    """(N, 4) int ``(u0, v0, u1, v1)`` per pose: a pixel box (exclusive ends, inside the image)
    holding every pixel the pose can cover, from its projected vertices (grown by a pixel;
    the whole image for a mesh reaching near the near plane; empty, u0 == u1, when it misses
    the image). Pixels of instance i lie in ``boxes[i]``, so per-object work can be cropped
    to it. None: not known (the whole image)."""


def gl_projection(K: np.ndarray, width: int, height: int, near: float, far: float) -> np.ndarray:
    """(4, 4) GL clip-from-camera matrix for an OpenCV camera ``K`` (3, 3).

    Maps OpenCV camera coordinates (x right, y down, z forward) so that window
    coordinates are ``(u + 0.5, v + 0.5)`` with ``(u, v)`` the OpenCV pixel, i.e. GL
    pixel ``(i, j)`` samples OpenCV pixel centre ``(i, j)`` and row j of the read-back
    image is image row v = j. ``near``/``far`` in metres.
    """
    fx, s, cx = K[0, 0], K[0, 1], K[0, 2]
    fy, cy = K[1, 1], K[1, 2]
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * fx / width
    P[0, 1] = 2.0 * s / width
    P[0, 2] = 2.0 * (cx + 0.5) / width - 1.0
    P[1, 1] = 2.0 * fy / height
    P[1, 2] = 2.0 * (cy + 0.5) / height - 1.0
    P[2, 2] = (far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = 1.0
    return P


class Renderer:
    """Renders posed meshes to metric depth + instance index images.

    ``width``/``height`` in pixels (change with ``resize``); ``near``/``far`` clip planes
    in metres. Meshes are uploaded once with ``add_mesh`` and referenced by key. Use as a
    context manager or call ``release()`` to free the GL objects (the shared context stays).
    """

    def __init__(self, width: int, height: int, near: float = 0.05, far: float = 10.0):
        if not 0 < near < far:
            raise ValueError(f"need 0 < near < far, got near={near}, far={far}")
        self.ctx = _context()
        self.near, self.far = float(near), float(far)
        self.progs = {inc: self.ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_fragment_shader(inc))
                      for inc in (False, True)}
        self._meshes: dict[Hashable, tuple] = {}
        self._vertices: dict[Hashable, np.ndarray] = {}
        self._cull: dict[Hashable, str | None] = {}
        self._fbo_parts: tuple = ()
        self._query = None
        self._generation = 0
        """Bumped by every pass that draws into the framebuffer (``_begin``): a ``PendingRender``
        of an older generation has been drawn over and draws itself again when read."""
        self.fbo = None
        self.width = self.height = 0
        self.resize(width, height)

    # -- resources ---------------------------------------------------------------------

    def resize(self, width: int, height: int) -> None:
        """Set the output size in pixels; the framebuffer is recreated only if it changes."""
        width, height = int(width), int(height)
        if width <= 0 or height <= 0:
            raise ValueError(f"render size must be positive, got {width}x{height}")
        if (width, height) == (self.width, self.height):
            return
        self._release_fbo()
        size = (width, height)
        z_rb = self.ctx.renderbuffer(size, components=1, dtype="f4")
        id_rb = self.ctx.renderbuffer(size, components=1, dtype="i4")
        cos_rb = self.ctx.renderbuffer(size, components=1, dtype="f4")
        depth_rb = self.ctx.depth_renderbuffer(size)
        self.fbo = self.ctx.framebuffer(color_attachments=[z_rb, id_rb, cos_rb], depth_attachment=depth_rb)
        self._fbo_parts = (z_rb, id_rb, cos_rb, depth_rb)
        self.width, self.height = width, height

    def add_mesh(self, key: Hashable, vertices: np.ndarray, faces: np.ndarray) -> None:
        """Upload a mesh: ``vertices`` (V, 3) metres in its model frame, ``faces`` (F, 3)
        vertex indices. Re-adding a key replaces its buffers."""
        vertices = np.ascontiguousarray(vertices, dtype=np.float32)
        faces = np.ascontiguousarray(faces, dtype=np.int32)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(
                f"add_mesh({key!r}): need vertices (V, 3) and faces (F, 3), got "
                f"{vertices.shape} and {faces.shape}"
            )
        if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise ValueError(f"add_mesh({key!r}): face indices out of range 0..{len(vertices) - 1}")
        self.remove_mesh(key)
        vbo = self.ctx.buffer(vertices.tobytes())
        ibo = self.ctx.buffer(faces.astype(np.uint32).tobytes())
        vaos = tuple(self.ctx.vertex_array(self.progs[inc], [(vbo, "3f", "in_pos")], ibo, index_element_size=4)
                     for inc in (False, True))
        self._meshes[key] = (*vaos, vbo, ibo)
        self._vertices[key] = _extreme_vertices(vertices.astype(np.float64))
        self._cull[key] = _cull_mode(vertices, faces)

    def remove_mesh(self, key: Hashable) -> None:
        """Free the buffers of ``key`` (no-op when unknown)."""
        for obj in self._meshes.pop(key, ()):
            obj.release()
        self._vertices.pop(key, None)
        self._cull.pop(key, None)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._meshes

    def _release_fbo(self) -> None:
        if self.fbo is not None:
            self.fbo.release()
        for rb in self._fbo_parts:
            rb.release()
        self.fbo, self._fbo_parts = None, ()

    def release(self) -> None:
        """Free every GL object of this renderer (meshes, framebuffer, program)."""
        for key in list(self._meshes):
            self.remove_mesh(key)
        self._release_fbo()
        for prog in self.progs.values():
            prog.release()
        self.progs = {}
        self.width = self.height = 0

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    # -- rendering ---------------------------------------------------------------------

    def _check(self, K: np.ndarray, n_poses: int) -> np.ndarray:
        """``K`` as (3, 3) float64, after checking the renderer and the inputs."""
        if self.fbo is None:
            raise RuntimeError("Renderer was released")
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must be (3, 3), got {K.shape}")
        if n_poses > np.iinfo(np.int16).max:
            raise ValueError(f"too many poses for int16 instance ids: {n_poses}")
        return K

    def _begin(self, K: np.ndarray, n_poses: int, region: tuple[int, int, int, int] | None = None) -> np.ndarray:
        """Check inputs, bind and clear the framebuffer (only ``region`` = (x, y, w, h) and
        drawing restricted to it, when given); returns the (4, 4) projection."""
        K = self._check(K, n_poses)
        self._generation += 1
        self.fbo.scissor = region
        self.fbo.use()
        self.ctx.viewport = (0, 0, self.width, self.height)
        self.ctx.disable(self.ctx.CULL_FACE)
        self.ctx.enable(self.ctx.DEPTH_TEST)
        self.ctx.depth_func = "<"
        self.fbo.depth_mask = True
        self.fbo.color_mask = ((True,) * 4,) * 3
        self.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0, viewport=region)
        return gl_projection(K, self.width, self.height, self.near, self.far)

    def _draw(self, proj: np.ndarray, key: Hashable, cam_from_model: np.ndarray, instance: int,
              incidence: bool = True) -> None:
        if key not in self._meshes:
            raise KeyError(f"mesh {key!r} was not added to the renderer (call add_mesh first)")
        T = np.asarray(cam_from_model, dtype=np.float64).reshape(4, 4)
        prog = self.progs[incidence]
        cull = None if incidence else self._cull[key]  # masks only: the synthetic data stay as they were
        if cull is None:
            self.ctx.disable(self.ctx.CULL_FACE)
        else:
            self.ctx.enable(self.ctx.CULL_FACE)
            self.ctx.front_face = "cw"  # counter-clockwise in the model is clockwise in the flipped rows
            self.ctx.cull_face = cull
        prog["mvp"].write((proj @ T).T.astype("f4").tobytes())
        prog["mv"].write(T.T.astype("f4").tobytes())
        prog["instance"].value = instance
        self._meshes[key][int(incidence)].render()

    def boxes(self, K: np.ndarray, poses: Sequence[tuple[Hashable, np.ndarray]]) -> np.ndarray:
        """(N, 4) int pixel box ``(u0, v0, u1, v1)`` of each ``(key, cam_from_model)``: see
        ``RenderOutput.boxes``. A pixel is drawn when its centre (u, v) lies in a projected
        triangle, hence between its vertices' extreme u and v; one pixel of margin covers the
        GPU's float32 rounding."""
        from trackagent.pixels import pose_box  # local: numba (~0.5 s) only once something renders

        K = np.ascontiguousarray(K, dtype=np.float64)
        out = np.zeros((len(poses), 4), dtype=np.int64)
        for i, (key, T) in enumerate(poses):
            if key not in self._vertices:
                raise KeyError(f"mesh {key!r} was not added to the renderer (call add_mesh first)")
            pose_box(self._vertices[key], T, K, self.near, self.width, self.height, out[i])
        return out

    def pixel_counts(self, K: np.ndarray, poses: Sequence[tuple[Hashable, np.ndarray]]) -> np.ndarray:
        """(N,) int: pixels each ``(key, cam_from_model)`` covers when rendered alone, i.e.
        its unoccluded silhouette area inside the image (for visib_fract).

        Occlusion queries, no read-back: per pose a depth-only pass, then a pass with
        depth test ``==`` that counts exactly one fragment per covered pixel.
        """
        proj = self._begin(K, len(poses))
        if self._query is None:
            self._query = self.ctx.query(samples=True)  # moderngl queries have no release()
        query = self._query
        counts = np.zeros(len(poses), dtype=np.int64)
        try:
            self.fbo.color_mask = ((False,) * 4,) * 3
            for i, (key, T) in enumerate(poses):
                self.fbo.clear(depth=1.0)
                self.ctx.depth_func = "<"
                self._draw(proj, key, T, i + 1)
                self.ctx.depth_func = "=="
                self.fbo.depth_mask = False
                with query:
                    self._draw(proj, key, T, i + 1)
                self.fbo.depth_mask = True
                counts[i] = query.samples
        finally:
            self.ctx.depth_func = "<"
            self.fbo.depth_mask = True
            self.fbo.color_mask = ((True,) * 4,) * 3
        return counts

    def render(self, K: np.ndarray, poses: Sequence[tuple[Hashable, np.ndarray]],
               incidence: bool = False) -> RenderOutput:
        """Draw every ``(key, cam_from_model)`` of ``poses`` in one pass.

        ``K`` (3, 3) OpenCV intrinsics for the current size; ``cam_from_model`` (4, 4)
        metres (any affine map is accepted, e.g. scaled unit primitives). Returns depth
        (H, W) float32 metres, the instance index image (H, W) int16 and, when
        ``incidence``, the (H, W) normal-vs-ray |cos| image, and the poses' pixel boxes.
        Only the union of the boxes is cleared, drawn (scissor) and read back: the pixels
        outside it are background in any case. Measured (2-core Xeon, llvmpipe, 640x480,
        5 objects of 4,000 faces): the clear of the whole framebuffer alone cost 3 ms.
        ``submit(...).result()``; ``submit`` alone lets the caller work while it rasterises.
        """
        return self.submit(K, poses, incidence).result()

    def submit(self, K: np.ndarray, poses: Sequence[tuple[Hashable, np.ndarray]],
               incidence: bool = False) -> "PendingRender":
        """``render`` 's pass drawn and flushed but not read back: llvmpipe rasterises it on its
        own threads meanwhile, so work the caller does between ``submit`` and
        ``PendingRender.result`` overlaps with it (the tracking loop submits the next frame's
        masks before it scores the current one). Same arguments as ``render``."""
        K = self._check(K, len(poses))
        poses = [(key, np.array(T, dtype=np.float64)) for key, T in poses]  # copies: the caller may change its own
        pending = PendingRender(self, K, poses, incidence, self.boxes(K, poses))
        pending._draw()
        return pending


class PendingRender:
    """A ``Renderer.submit`` pass: its inputs, its pixel boxes, and its picture in the renderer's
    framebuffer until ``result`` reads it back. A pass the renderer made in between (another
    ``render``, ``submit`` or ``pixel_counts``) has drawn over it: ``result`` then draws it again,
    so it always returns what ``render`` would."""

    def __init__(self, renderer: Renderer, K: np.ndarray, poses: list, incidence: bool, boxes: np.ndarray):
        self.renderer, self.K, self.poses, self.incidence, self.boxes = renderer, K, poses, incidence, boxes
        drawn = boxes[boxes[:, 0] < boxes[:, 2]]
        u0, v0 = drawn[:, :2].min(0) if len(drawn) else (0, 0)
        u1, v1 = drawn[:, 2:].max(0) if len(drawn) else (0, 0)
        self.region = (int(u0), int(v0), int(u1 - u0), int(v1 - v0))
        """The union of the boxes (x, y, w, h): cleared, drawn and read."""
        self._generation = -1
        self._size = (renderer.width, renderer.height)
        self._output: RenderOutput | None = None

    def matches(self, K: np.ndarray, poses: Sequence[tuple[Hashable, np.ndarray]], incidence: bool = False) -> bool:
        """Whether ``render(K, poses, incidence)`` draws this pass: the same renderer size,
        intrinsics, keys and poses, bit for bit (a NaN pose never matches)."""
        r = self.renderer
        return (incidence == self.incidence and r.fbo is not None and len(poses) == len(self.poses)
                and (r.width, r.height) == self._size and np.array_equal(np.asarray(K, dtype=np.float64), self.K)
                and all(key == k and np.array_equal(np.asarray(T, dtype=np.float64), P)
                        for (key, T), (k, P) in zip(poses, self.poses)))

    def _draw(self) -> None:
        r = self.renderer
        self._size = (r.width, r.height)
        if self.region[2] == 0:  # nothing of any pose in the image: no pass
            return
        proj = r._begin(self.K, len(self.poses), self.region)
        for index, (key, cam_from_model) in enumerate(self.poses):
            if self.boxes[index, 0] < self.boxes[index, 2]:  # else it misses the image
                r._draw(proj, key, cam_from_model, index + 1, self.incidence)
        r.fbo.scissor = None
        self._generation = r._generation
        _gl_flush()

    def result(self) -> RenderOutput:
        """The pass's images (``Renderer.render`` 's output), read back once and kept."""
        if self._output is not None:
            return self._output
        r = self.renderer
        r._check(self.K, len(self.poses))
        shape = (r.height, r.width)
        depth = np.zeros(shape, dtype=np.float32)
        inst = np.full(shape, -1, dtype=np.int16)
        cos = np.ones(shape, dtype=np.float32) if self.incidence else None
        region = self.region
        if region[2] > 0:
            if self._generation != r._generation or self._size != (r.width, r.height):
                self._draw()  # drawn over (or resized) since the submit
            fbo = r.fbo
            u0, v0, w, h = region
            crop = (slice(v0, v0 + h), slice(u0, u0 + w))

            def read(attachment: int, dtype: str) -> np.ndarray:
                data = fbo.read(viewport=region, components=1, attachment=attachment, dtype=dtype)
                return np.frombuffer(data, dtype).reshape(h, w)

            depth[crop] = read(0, "f4")
            inst[crop] = read(1, "i4") - 1
            if self.incidence:
                cos[crop] = np.where(inst[crop] < 0, np.float32(1.0), read(2, "f4"))
        self._output = RenderOutput(depth=depth, instance=inst, incidence=cos, boxes=self.boxes)
        return self._output
