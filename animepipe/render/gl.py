"""Headless OpenGL rendering of the deformed face with moderngl on EGL.

EGL needs no display: Mesa's llvmpipe renders on the CPU, a GPU driver with EGL on the GPU.
The fragment shader writes two images at once: 8-bit sRGB (for PNG and video) and, when
asked, linear half floats (for EXR). The projection flips y so that the read-back rows come
out top-down, and read-backs go into caller-owned buffers, so a frame allocates nothing.
"""

from __future__ import annotations

import fnmatch
import logging
from dataclasses import dataclass

import numpy as np

from animepipe.render.mesh import Mesh, NormalCalculator
from animepipe.render.params import LIGHT, MaterialParams

log = logging.getLogger(__name__)
_M = MaterialParams  # the defaults of a material key the config leaves out

INSTALL_HINT = (
    "install the Debian packages libegl1 libegl-mesa0 libgl1-mesa-dri "
    "(apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri), or a GPU driver with EGL"
)

MAX_LIGHTS = 8


class GLUnavailable(RuntimeError):
    """No OpenGL context could be made; the message says what to install."""


def create_context():
    """A standalone moderngl context on EGL (OpenGL 3.3 core or later).

    Raises
    ------
    GLUnavailable
        With the packages to install when moderngl or EGL is missing.
    """
    try:
        import moderngl
    except ImportError as exc:
        raise GLUnavailable(f"cannot import moderngl ({exc}): pip install moderngl") from None
    try:
        return moderngl.create_standalone_context(backend="egl", require=330)
    except Exception as exc:  # moderngl/glcontext raise plain Exceptions for a missing EGL
        raise GLUnavailable(f"cannot create an OpenGL context with EGL ({exc}); {INSTALL_HINT}") from None


def renderer_string(ctx) -> str:
    """``GL_RENDERER (GL_VERSION)`` of a context, e.g. ``llvmpipe (LLVM 15.0.6, 256 bits) (4.5 ...)``."""
    return f"{ctx.info['GL_RENDERER']} ({ctx.info['GL_VERSION']})"


# --------------------------------------------------------------------------- camera
@dataclass
class Camera:
    """A pinhole camera in world coordinates (mesh units)."""

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov_deg: float
    near: float
    far: float

    def view(self) -> np.ndarray:
        """World-to-camera matrix, shape (4, 4) (camera looks down -z, y up)."""
        f = _unit(self.target - self.eye)
        s = _unit(np.cross(f, self.up))
        u = np.cross(s, f)
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = s, u, -f
        m[:3, 3] = -m[:3, :3] @ self.eye
        return m

    def projection(self, aspect: float) -> np.ndarray:
        """OpenGL perspective matrix, shape (4, 4), with y flipped (rows read back top-down)."""
        t = 1.0 / np.tan(np.radians(self.fov_deg) / 2)
        n, f = self.near, self.far
        p = np.zeros((4, 4))
        p[0, 0] = t / aspect
        p[1, 1] = -t  # the flip
        p[2, 2] = (f + n) / (n - f)
        p[2, 3] = 2 * f * n / (n - f)
        p[3, 2] = -1.0
        return p

    def basis(self) -> np.ndarray:
        """Camera axes in world coordinates as columns (right, up, back), shape (3, 3)."""
        f = _unit(self.target - self.eye)
        s = _unit(np.cross(f, self.up))
        return np.stack([s, np.cross(s, f), -f], axis=1)


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    if n == 0:
        raise ValueError("zero-length direction")
    return v / n


def frame_camera(
    *,
    center: np.ndarray,
    radius: float,
    forward: np.ndarray,
    up: np.ndarray,
    fov_deg: float,
    aspect: float,
    azimuth_deg: float = 0.0,
    elevation_deg: float = 0.0,
    distance: float | None = None,
    margin: float = 1.1,
) -> Camera:
    """A camera looking at a sphere from the face's front.

    Parameters
    ----------
    center : ndarray, shape (3,)
        What to look at (world, mesh units).
    radius : float
        Radius that must fit in the image (mesh units).
    forward, up : ndarray, shape (3,)
        The face's forward (out of the face) and up directions, world coordinates.
    fov_deg : float
        Vertical field of view.
    aspect : float
        Width / height.
    azimuth_deg, elevation_deg : float
        Camera turned about ``up`` (positive: towards the face's left) and raised.
    distance : float, optional
        Eye-to-centre distance; by default the sphere just fits (times ``margin``).
    """
    up = _unit(up)
    fwd = _unit(forward - np.dot(forward, up) * up)
    half = np.radians(fov_deg) / 2
    half_x = np.arctan(np.tan(half) * aspect)
    if distance is None:
        distance = margin * radius / np.sin(min(half, half_x))
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    side = np.cross(up, fwd)
    d = np.cos(el) * (np.cos(az) * fwd + np.sin(az) * side) + np.sin(el) * up
    eye = np.asarray(center, dtype=np.float64) + distance * d
    return Camera(
        eye=eye,
        target=np.asarray(center, dtype=np.float64),
        up=up,
        fov_deg=fov_deg,
        near=max(distance - 4 * radius, distance * 0.05),
        far=distance + 4 * radius,
    )


# ----------------------------------------------------------------------------- colour
def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] to linear (IEC 61966-2-1)."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


# Shading code shared by both shader stages; PHONG picks per-pixel lighting, otherwise
# lighting runs per vertex (Gouraud, as in the paper's Fig. 7), which on llvmpipe halves the
# fragment cost. TEXTURED multiplies a per-pixel sRGB texture into the albedo.
_COMMON = """
#version 330
#define PHONG %(phong)d
#define TEXTURED %(textured)d
#define MAX_LIGHTS %(n)d
uniform vec3 u_eye;
uniform int u_n_lights;
uniform vec3 u_light_dir[MAX_LIGHTS];
uniform vec3 u_light_color[MAX_LIGHTS];
uniform vec3 u_ambient;
uniform float u_specular;
uniform float u_shininess;
vec3 encode(vec3 c) {
    c = clamp(c, 0.0, 1.0);
    return mix(c * 12.92, 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, step(0.0031308, c));
}
vec3 decode(vec3 c) {
    return mix(c / 12.92, pow((c + 0.055) / 1.055, vec3(2.4)), step(0.04045, c));
}
// diffuse light (ambient included) and specular light at a surface point
void light(vec3 n, vec3 p, out vec3 diffuse, out vec3 spec) {
    vec3 v = normalize(u_eye - p);
    if (dot(n, v) < 0.0) n = -n;  // two-sided: inner mouth and open mesh borders
    diffuse = u_ambient;
    spec = vec3(0.0);
    for (int i = 0; i < u_n_lights; ++i) {
        vec3 l = u_light_dir[i];
        float ndl = max(dot(n, l), 0.0);
        vec3 h = normalize(l + v);
        diffuse += u_light_color[i] * ndl;
        float s = ndl > 0.0 ? u_specular * pow(max(dot(n, h), 0.0), u_shininess) : 0.0;
        spec += u_light_color[i] * s;
    }
}
"""

_VERTEX = """
uniform mat4 u_model;
uniform mat4 u_view_proj;
in vec3 in_pos;
in vec3 in_normal;
in vec3 in_color;
in vec2 in_uv;
out vec3 v_world;
out vec3 v_normal;
out vec3 v_color;
out vec2 v_uv;
out vec3 v_diffuse;
out vec3 v_spec;
out vec3 v_srgb;
void main() {
    vec4 w = u_model * vec4(in_pos, 1.0);
    v_world = w.xyz;
    v_normal = mat3(u_model) * in_normal;  // rigid: the rotation is its own inverse transpose
    v_color = in_color;
    v_uv = in_uv;
#if !PHONG
    light(normalize(v_normal), v_world, v_diffuse, v_spec);
    v_color = in_color * v_diffuse + v_spec;  // linear
    v_srgb = encode(v_color);
#endif
    gl_Position = u_view_proj * w;
}
"""

_FRAGMENT = """
uniform sampler2D u_texture;
in vec3 v_world;
in vec3 v_normal;
in vec3 v_color;
in vec2 v_uv;
in vec3 v_diffuse;
in vec3 v_spec;
in vec3 v_srgb;
layout(location = 0) out vec4 out_srgb;
layout(location = 1) out vec4 out_linear;
void main() {
#if PHONG
    vec3 diffuse, spec;
    light(normalize(v_normal), v_world, diffuse, spec);
    vec3 albedo = v_color;
#if TEXTURED
    albedo *= decode(texture(u_texture, v_uv).rgb);
#endif
    vec3 c = albedo * diffuse + spec;
    out_srgb = vec4(encode(c), 1.0);
#elif TEXTURED
    vec3 albedo = decode(texture(u_texture, v_uv).rgb);
    vec3 c = albedo * (v_color - v_spec) + v_spec;  // v_color = base * diffuse + spec
    out_srgb = vec4(encode(c), 1.0);
#else
    vec3 c = v_color;
    out_srgb = vec4(v_srgb, 1.0);  // encoded per vertex: cheaper, and Gouraud-like anyway
#endif
    out_linear = vec4(c, 1.0);
}
"""


# FXAA (after Lottes's FXAA 3.11 "console" variant): one full-screen pass that blends each
# pixel along the local edge direction found from the luma of its four diagonal neighbours
# (sRGB-encoded values, as FXAA is meant for); pixels without an edge are passed through. On
# llvmpipe it costs a few ms a frame where 4x MSAA doubles the whole draw. An edge pixel of
# the EXR is the PNG's decoded, so the EXR stays the PNG's linear twin.
_FXAA_VERTEX = """
#version 330
void main() {
    vec2 p = vec2((gl_VertexID << 1) & 2, gl_VertexID & 2);  // one triangle covering the screen
    gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}
"""

_FXAA_FRAGMENT = """
#version 330
#define LINEAR %(linear)d
uniform sampler2D u_srgb;
uniform sampler2D u_lin;
uniform vec2 u_texel;
uniform ivec2 u_last;
layout(location = 0) out vec4 out_srgb;
layout(location = 1) out vec4 out_linear;
const float REDUCE_MIN = 1.0 / 128.0;
const float REDUCE_MUL = 1.0 / 8.0;
const float SPAN_MAX = 8.0;
float luma(vec3 c) { return dot(c, vec3(0.299, 0.587, 0.114)); }
vec3 dec(vec3 c) { return mix(c / 12.92, pow((c + 0.055) / 1.055, vec3(2.4)), step(0.04045, c)); }
float at(ivec2 p) { return luma(texelFetch(u_srgb, clamp(p, ivec2(0), u_last), 0).rgb); }
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    vec3 m = texelFetch(u_srgb, p, 0).rgb;
    float lm = luma(m);
    float lnw = at(p + ivec2(-1, -1)), lne = at(p + ivec2(1, -1));
    float lsw = at(p + ivec2(-1, 1)), lse = at(p + ivec2(1, 1));
    float lmin = min(lm, min(min(lnw, lne), min(lsw, lse)));
    float lmax = max(lm, max(max(lnw, lne), max(lsw, lse)));
    if (lmax - lmin < max(1.0 / 24.0, lmax * 0.125)) {  // no edge here: keep the pixel
        out_srgb = vec4(m, 1.0);
#if LINEAR
        out_linear = vec4(texelFetch(u_lin, p, 0).rgb, 1.0);
#else
        out_linear = vec4(0.0);
#endif
        return;
    }
    vec2 uv = gl_FragCoord.xy * u_texel;
    vec2 dir = vec2(-((lnw + lne) - (lsw + lse)), (lnw + lsw) - (lne + lse));
    float reduce = max((lnw + lne + lsw + lse) * 0.25 * REDUCE_MUL, REDUCE_MIN);
    float rcp_min = 1.0 / (min(abs(dir.x), abs(dir.y)) + reduce);
    dir = clamp(dir * rcp_min, -SPAN_MAX, SPAN_MAX) * u_texel;
    vec2 a0 = uv + dir * (1.0 / 3.0 - 0.5), a1 = uv + dir * (2.0 / 3.0 - 0.5);
    vec2 b0 = uv - dir * 0.5, b1 = uv + dir * 0.5;
    vec3 ra = 0.5 * (texture(u_srgb, a0).rgb + texture(u_srgb, a1).rgb);
    vec3 rb = 0.5 * ra + 0.25 * (texture(u_srgb, b0).rgb + texture(u_srgb, b1).rgb);
    float lb = luma(rb);
    vec3 c = ((lb < lmin) || (lb > lmax)) ? ra : rb;
    out_srgb = vec4(c, 1.0);
#if LINEAR
    // an edge pixel of the EXR is the PNG's, decoded (clipped to 1, 8 bits): filtering the
    // unclipped image would let highlights bleed across the edge
    out_linear = vec4(dec(c), 1.0);
#else
    out_linear = vec4(0.0);
#endif
}
"""


class Renderer:
    """Draws one mesh topology, frame after frame, into an offscreen framebuffer.

    Parameters
    ----------
    mesh : Mesh
        The face at rest (topology, materials, UVs).
    width, height : int
        Image size in pixels.
    camera : Camera
        World coordinates, mesh units.
    lights : list of dict
        ``{"direction": [x, y, z], "color": [r, g, b], "intensity": float}``, the direction
        pointing towards the light in camera coordinates (x right, y up, z towards the viewer).
    ambient : float or sequence of 3 floats
        Linear ambient light.
    material : dict
        ``{"color": sRGB [r, g, b], "specular": float, "shininess": float,
        "colors": {material-name pattern: sRGB [r, g, b]}, "hide": [patterns]}``.
    background : sequence of 3 floats
        sRGB background colour.
    texture : ndarray, shape (h, w, 3 or 4), uint8, optional
        sRGB texture image, top row first; needs a mesh with UVs.
    samples : int
        MSAA samples (0 = none).
    fxaa : bool
        Anti-alias with one FXAA pass after drawing (cheap on a CPU renderer; combines with MSAA).
    linear : bool
        Also render the linear half-float image (for EXR).
    shading : str
        ``gouraud`` (lighting per vertex, fast) or ``phong`` (per pixel).
    cull : bool
        Skip triangles facing away (needs a consistently oriented mesh).
    ctx : moderngl.Context, optional
        Reuse a context (one is created otherwise).
    """

    def __init__(
        self,
        *,
        mesh: Mesh,
        width: int,
        height: int,
        camera: Camera,
        lights: list[dict],
        ambient,
        material: dict,
        background=(0.1, 0.1, 0.12),
        texture: np.ndarray | None = None,
        samples: int = 0,
        fxaa: bool = False,
        linear: bool = False,
        shading: str = "gouraud",
        cull: bool = True,
        ctx=None,
    ):
        if shading not in ("gouraud", "phong"):
            raise ValueError(f"shading must be gouraud or phong, got {shading!r}")
        self.shading = shading
        self.cull = bool(cull)
        self._own_ctx = ctx is None
        self.ctx = ctx or create_context()
        self.width, self.height = int(width), int(height)
        self.linear = bool(linear)
        self.mesh = mesh
        self._build_geometry(mesh, material, texture is not None)
        # normals of the drawn triangles only (hidden overlays neither shade nor cost)
        self._normals = NormalCalculator(mesh.triangles[self._shown], mesh.n_vertices)
        self._build_program(camera, lights, ambient, material, texture is not None)
        self.fxaa = bool(fxaa)
        self._build_targets(samples, background)
        self._texture = None
        if texture is not None:
            self._set_texture(texture)

    # -- set-up -------------------------------------------------------------------------
    def _build_geometry(self, mesh: Mesh, material: dict, textured: bool) -> None:
        tris = mesh.triangles
        hide = material.get("hide", list(_M.hide))
        shown = np.ones(mesh.n_triangles, dtype=bool)
        for i, name in enumerate(mesh.materials):
            if any(fnmatch.fnmatch(name, p) for p in hide):
                shown[mesh.tri_material == i] = False
        if textured:
            if not mesh.has_uvs:
                raise ValueError("a texture needs a mesh with texture coordinates on every face")
            # One render vertex per (vertex, uv) pair: UV seams split vertices.
            key = tris.astype(np.int64) * (len(mesh.uvs) + 1) + mesh.tri_uvs
            uniq, inverse = np.unique(key.ravel(), return_inverse=True)
            self.source = uniq // (len(mesh.uvs) + 1)
            uv = mesh.uvs[uniq % (len(mesh.uvs) + 1)]
            rtris = inverse.reshape(-1, 3)
        else:
            self.source = np.arange(mesh.n_vertices)
            uv = np.zeros((mesh.n_vertices, 2))
            rtris = tris
        self.identity_source = not textured
        base = srgb_to_linear(material.get("color", _M.color))
        per_mat = np.tile(base, (len(mesh.materials), 1))
        for pattern, rgb in material.get("colors", _M().colors).items():
            for i, name in enumerate(mesh.materials):
                if fnmatch.fnmatch(name, pattern):
                    per_mat[i] = srgb_to_linear(rgb)
        vcolor = np.tile(base, (mesh.n_vertices, 1))
        vcolor[tris.ravel()] = per_mat[np.repeat(mesh.tri_material, 3)]
        n_r = len(self.source)
        self._pos = np.zeros((n_r, 3), dtype=np.float32)
        self._nrm = np.zeros((n_r, 3), dtype=np.float32)
        ctx = self.ctx
        self._vbo_pos = ctx.buffer(reserve=self._pos.nbytes, dynamic=True)
        self._vbo_nrm = ctx.buffer(reserve=self._nrm.nbytes, dynamic=True)
        # v, 1 - v: OBJ's v runs up, the texture is uploaded top row first
        uvf = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]]).astype(np.float32)
        self._vbo_static = ctx.buffer(np.hstack([vcolor[self.source].astype(np.float32), uvf]).tobytes())
        self._ibo = ctx.buffer(np.ascontiguousarray(rtris[shown], dtype=np.int32).tobytes())
        self.n_triangles = int(shown.sum())
        self._shown = shown

    def _build_program(
        self, camera: Camera, lights: list[dict], ambient, material: dict, textured: bool
    ) -> None:
        if len(lights) > MAX_LIGHTS:
            raise ValueError(f"at most {MAX_LIGHTS} lights")
        head = _COMMON % {"phong": int(self.shading == "phong"), "textured": int(textured), "n": MAX_LIGHTS}
        prog = self.ctx.program(vertex_shader=head + _VERTEX, fragment_shader=head + _FRAGMENT)
        self._prog = prog
        self._vao = self.ctx.vertex_array(
            prog,
            [
                (self._vbo_pos, "3f", "in_pos"),
                (self._vbo_nrm, "3f", "in_normal"),
                (self._vbo_static, "3f 2f", "in_color", "in_uv"),
            ],
            index_buffer=self._ibo,
            index_element_size=4,
            skip_errors=True,
        )  # attributes a variant does not use
        self.camera = camera
        vp = camera.projection(self.width / self.height) @ camera.view()
        prog["u_view_proj"].write(vp.T.astype("f4").tobytes())  # GLSL is column-major
        prog["u_eye"].value = tuple(camera.eye)
        basis = camera.basis()
        dirs = np.zeros((MAX_LIGHTS, 3), dtype="f4")
        cols = np.zeros((MAX_LIGHTS, 3), dtype="f4")
        for i, light in enumerate(lights):
            dirs[i] = _unit(basis @ np.asarray(light["direction"], dtype=np.float64))
            cols[i] = (np.asarray(light.get("color", LIGHT["color"]))
                       * float(light.get("intensity", LIGHT["intensity"])))
        prog["u_light_dir"].write(dirs.tobytes())
        prog["u_light_color"].write(cols.tobytes())
        prog["u_n_lights"].value = len(lights)
        amb = np.broadcast_to(np.asarray(ambient, dtype=np.float64), (3,))
        prog["u_ambient"].value = tuple(amb)
        prog["u_specular"].value = float(material.get("specular", _M.specular))
        prog["u_shininess"].value = float(material.get("shininess", _M.shininess))
        self.set_model(np.eye(4))

    def _build_targets(self, samples: int, background) -> None:
        ctx, size = self.ctx, (self.width, self.height)
        self._srgb = ctx.texture(size, 4, dtype="f1")
        self._lin = ctx.texture(size, 4, dtype="f2") if self.linear else None
        resolved = [self._srgb] + ([self._lin] if self.linear else [])
        self._fxaa = None
        if self.fxaa:
            # draw (and resolve MSAA) into scene textures; the FXAA pass writes the read-back ones
            scene = [ctx.texture(size, 4, dtype="f1")]
            scene += [ctx.texture(size, 4, dtype="f2")] if self.linear else []
            for t in scene:
                t.repeat_x = t.repeat_y = False
            self._scene = scene
            self._fbo_out = ctx.framebuffer(color_attachments=resolved)
            self._depth = ctx.depth_renderbuffer(size)
            self._fbo_scene = ctx.framebuffer(color_attachments=scene, depth_attachment=self._depth)
            prog = ctx.program(
                vertex_shader=_FXAA_VERTEX, fragment_shader=_FXAA_FRAGMENT % {"linear": int(self.linear)}
            )
            prog["u_texel"].value = (1.0 / self.width, 1.0 / self.height)
            prog["u_last"].value = (self.width - 1, self.height - 1)
            prog["u_srgb"].value = 1
            if self.linear:
                prog["u_lin"].value = 2
            self._fxaa = (prog, ctx.vertex_array(prog, []))
            drawn = scene
        else:
            self._depth = ctx.depth_renderbuffer(size)
            self._fbo_out = ctx.framebuffer(color_attachments=resolved, depth_attachment=self._depth)
            self._fbo_scene = self._fbo_out
            drawn = resolved
        self._ms = None
        if samples > 0:
            ms = [ctx.renderbuffer(size, 4, samples=samples, dtype="f1")]
            if self.linear:
                ms.append(ctx.renderbuffer(size, 4, samples=samples, dtype="f2"))
            self._ms_depth = ctx.depth_renderbuffer(size, samples=samples)
            self._ms = ctx.framebuffer(color_attachments=ms, depth_attachment=self._ms_depth)
            # one-attachment views for resolving each image (a blit resolves attachment 0)
            self._ms_views = [ctx.framebuffer(color_attachments=[a]) for a in ms]
            self._out_views = [ctx.framebuffer(color_attachments=[t]) for t in drawn]
        target = self._ms or self._fbo_scene
        self._target = target
        bg_srgb = np.clip(np.asarray(background, dtype=np.float64), 0, 1)
        bg_lin = srgb_to_linear(bg_srgb)
        atts = target.color_attachments
        # Each image needs its own clear colour: clear through one-attachment framebuffers.
        self._clears = [(ctx.framebuffer(color_attachments=[atts[0]]), tuple(bg_srgb) + (1.0,))]
        if self.linear:
            self._clears.append((ctx.framebuffer(color_attachments=[atts[1]]), tuple(bg_lin) + (1.0,)))
        self._clear_depth = ctx.framebuffer(depth_attachment=target.depth_attachment)

    def _set_texture(self, image: np.ndarray) -> None:
        img = np.ascontiguousarray(image[..., :3], dtype=np.uint8)
        h, w = img.shape[:2]
        self._texture = self.ctx.texture((w, h), 3, img.tobytes())
        self._texture.build_mipmaps()
        self._texture.use(0)
        self._prog["u_texture"].value = 0

    # -- per frame ---------------------------------------------------------------------
    def set_model(self, model: np.ndarray) -> None:
        """Head-to-world transform of the next draws, shape (4, 4), mesh units."""
        self._prog["u_model"].write(np.ascontiguousarray(np.asarray(model).T, dtype="f4").tobytes())

    def draw(self, vertices: np.ndarray, model: np.ndarray | None = None) -> None:
        """Draw the mesh with these vertex positions.

        Parameters
        ----------
        vertices : ndarray, shape (n_vertices, 3), float32
            Deformed positions in head coordinates, mesh units.
        model : ndarray, shape (4, 4), optional
            Head-to-world transform (mesh units); the previous one when None.
        """
        if model is not None:
            self.set_model(model)
        normals = self._normals(vertices)
        if self.identity_source:
            self._pos[:] = vertices
            self._nrm[:] = normals
        else:
            np.take(vertices, self.source, axis=0, out=self._pos)
            np.take(normals, self.source, axis=0, out=self._nrm)
        self._vbo_pos.write(self._pos)
        self._vbo_nrm.write(self._nrm)
        ctx = self.ctx
        for fbo, colour in self._clears:
            fbo.clear(*colour)
        self._clear_depth.clear(depth=1.0)
        self._target.use()
        ctx.enable(ctx.DEPTH_TEST)
        if self.cull:
            ctx.enable(ctx.CULL_FACE)
            ctx.front_face = "cw"  # counter-clockwise outside, mirrored by the y flip
        else:
            ctx.disable(ctx.CULL_FACE)
        self._vao.render()
        if self._ms is not None:
            for src, dst in zip(self._ms_views, self._out_views):
                ctx.copy_framebuffer(dst, src)
        if self._fxaa is not None:
            prog, vao = self._fxaa
            ctx.disable(ctx.DEPTH_TEST | ctx.CULL_FACE)
            for unit, tex in enumerate(self._scene, start=1):
                tex.use(unit)
            self._fbo_out.use()
            vao.render(mode=ctx.TRIANGLES, vertices=3)
            if self._texture is not None:
                self._texture.use(0)

    def read_srgb(self, out: np.ndarray) -> np.ndarray:
        """Read the 8-bit sRGB image into ``out`` (shape (height, width, 3), uint8, rows top-down)."""
        self._fbo_out.read_into(out, components=3, attachment=0, dtype="f1")
        return out

    def read_linear(self, out: np.ndarray) -> np.ndarray:
        """Read the linear image into ``out`` (shape (height, width, 3), float16)."""
        if not self.linear:
            raise RuntimeError("renderer made without the linear image")
        self._fbo_out.read_into(out, components=3, attachment=1, dtype="f2")
        return out

    def gl_renderer(self) -> str:
        return renderer_string(self.ctx)

    def release(self) -> None:
        """Free the GL objects (the context too, when this renderer made it)."""
        for obj in (self._vao, self._prog, self._vbo_pos, self._vbo_nrm, self._vbo_static, self._ibo):
            obj.release()
        if self._fxaa is not None:
            for obj in self._fxaa:
                obj.release()
        if self._own_ctx:
            self.ctx.release()
