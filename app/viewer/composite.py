"""The composite: per-component radiance -> the image the window and the bench show.

One shader (``shaders/fullscreen.vert`` + ``shaders/composite.frag``) sums the
component textures D, ID, IG, IS, H with display weights, applies an exposure
of ``2**exposure_stops``, and then either writes the linear sum (mode
``"linear"``, RGBA32F, for error measures) or tone maps it and encodes it as
8-bit sRGB (mode ``"display"``, RGBA8, what the window shows).
:func:`composite_reference` is the same mapping in numpy, operation for
operation; on Mesa llvmpipe the two agree bit for bit.

Per pixel and channel (float32 throughout):

1. a non-finite texel (NaN, +-Inf) counts as 0;
2. ``sum = w_D*D + w_ID*ID + w_IG*IG + w_IS*IS + w_H*H``, in this order;
3. ``x = sum * scale``, ``scale = float32(2**exposure_stops)``; a NaN becomes
   0 and +-Inf (overflow of finite inputs) +-FLT_MAX. Mode ``"linear"`` stops here.
4. tone map, then the sRGB code of the result clamped to [0, 1]:

   - ``clip``: ``x`` itself. The code is exactly ``app.files.imageio.tonemap(x, 1.0)``,
     the PNG writer's mapping (clamp to [0, 1], piecewise sRGB OETF,
     ``round(255 v)``), for every float32 ``x``.
   - ``reinhard``: Reinhard et al. (2002) global operator on Rec. 709
     luminance, ``c / (1 + L)`` with ``c = clamp(x, 0, 1e30)`` and
     ``L = Y_r c_r + Y_g c_g + Y_b c_b``, the weights ``metric.colour.LUMINANCE_709``
     as float32: luminance ``L`` maps to ``L / (1 + L)``, hue is kept, and saturated
     colours may still clip.
   - ``aces``: Narkowicz's (2015) fit of the ACES filmic curve, per channel,
     ``c (2.51 c + 0.03) / (c (2.43 c + 0.59) + 0.14)`` with
     ``c = clamp(x, 0, 64)`` (the curve reaches 1 at c ~ 7.2); without the
     fit's usual 0.6 pre-scale (that is an exposure of -0.74 stops).

The sRGB code is found without evaluating the OETF on the GPU: ``k`` is the
number of thresholds ``t_k`` (``k = 1..255``, the smallest float32 whose code
under ``app.files.imageio.tonemap`` is ``k``) with ``num >= t_k * den``, where the
tone-mapped value is ``num / den`` (``den = 1`` for ``clip``). Comparisons and
float32 products round the same everywhere, so GL and numpy agree exactly
(a GPU ``pow`` or division would not).

Differences from ``app.files.imageio.tonemap`` on a raw sum: a non-finite texel is 0
before the weighting (one NaN component does not blank a pixel), and the sum is
float32. llvmpipe flushes denormals to zero (inputs and results of each
operation); the reference does the same, which only matters below 1.2e-38.
"""
from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np

from metric.colour import LUMINANCE_709
from tracer.path_classes import COMPONENTS

from ..errors import GLUnavailable
from ..files.imageio import tonemap as _png_tonemap

TONEMAPS = ("clip", "reinhard", "aces")
MODES = ("display", "linear")
PRESETS = {  # display-weight presets, as the viewer's toggles name them
    "D": ("D",),
    "D+ID": ("D", "ID"),
    "D+ID+IG": ("D", "ID", "IG"),
    "silver": ("D", "ID", "IG", "IS"),
    "gold": COMPONENTS,
}
MAX_EXPOSURE_STOPS = 100.0  # 2**100 and 2**-100 are normal float32 numbers

SHADER_DIR = Path(__file__).resolve().parents[2] / "shaders"
"""Source tree and editable install: the repository's shaders/; a normal install puts
shaders/ next to app/ in site-packages (pyproject.toml, [tool.setuptools.package-data])."""

_F32 = np.float32
_FLT_MIN = _F32(np.finfo(np.float32).tiny)
_FLT_MAX = _F32(np.finfo(np.float32).max)
_LUMINANCE = LUMINANCE_709.astype(np.float32)  # the weights in float32, as the shader gets them (u_luminance)


# ---------------------------------------------------------------- parameters

def exposure_scale(exposure_stops: float) -> np.float32:
    """``float32(2**exposure_stops)``, the scale both the shader and the reference use."""
    stops = float(exposure_stops)
    if not math.isfinite(stops) or abs(stops) > MAX_EXPOSURE_STOPS:
        raise ValueError(f"exposure_stops must be finite and within +-{MAX_EXPOSURE_STOPS:g}, "
                         f"got {exposure_stops!r}")
    return _F32(2.0 ** stops)


def weight_vector(weights: dict[str, float]) -> np.ndarray:
    """(5,) float32 display weights in COMPONENTS order; a component not named gets 0."""
    unknown = sorted(set(weights) - set(COMPONENTS))
    if unknown:
        raise ValueError(f"unknown component(s) {', '.join(unknown)} in weights; "
                         f"expected some of {', '.join(COMPONENTS)}")
    w = np.array([float(weights.get(c, 0.0)) for c in COMPONENTS], dtype=np.float64)
    if not np.all(np.isfinite(w)) or np.any(np.abs(w) > _FLT_MAX):
        raise ValueError(f"display weights must be finite float32 numbers, got {weights!r}")
    return w.astype(np.float32)


def preset_weights(name: str) -> dict[str, float]:
    """Weights 1 for the components of a preset (``"D"``, ``"D+ID"``, ``"D+ID+IG"``,
    ``"silver"`` = D+ID+IG+IS, ``"gold"`` = all), 0 for the others."""
    if name not in PRESETS:
        raise ValueError(f"unknown weight preset {name!r}; expected one of {', '.join(PRESETS)}")
    return {c: (1.0 if c in PRESETS[name] else 0.0) for c in COMPONENTS}


def _check_choice(value: str, choices: tuple[str, ...], what: str) -> int:
    if value not in choices:
        raise ValueError(f"unknown {what} {value!r}; expected one of {', '.join(choices)}")
    return choices.index(value)


@functools.cache
def srgb_thresholds() -> np.ndarray:
    """(256,) float32: entry k (1..255) is the smallest float32 x in [0, 1] with
    ``app.files.imageio.tonemap(x, 1.0) >= k``; entry 0 is 0 (unused).

    Found by bisection over float32 bit patterns (ordered like the values for
    x >= 0). The PNG mapping is non-decreasing and steps by one code at a time
    over all float32 in [0, 1] (checked once over all 1,065,353,217 of them), so for every float32
    x, ``tonemap(x) == #{k >= 1: x >= t_k}``.
    """
    k = np.arange(1, 256)
    lo = np.zeros(255, np.int64)  # code(lo) < k
    hi = np.full(255, int(np.float32(1.0).view(np.uint32)), np.int64)  # code(hi) >= k
    while np.any(hi - lo > 1):
        mid = (lo + hi) // 2
        code = _png_tonemap(mid.astype(np.uint32).view(np.float32), 1.0).astype(np.int64)
        above = code >= k
        hi = np.where(above, mid, hi)
        lo = np.where(above, lo, mid)
    out = np.zeros(256, np.float32)
    out[1:] = hi.astype(np.uint32).view(np.float32)
    return out


# ---------------------------------------------------------------- the numpy reference

def _ftz(x: np.ndarray) -> np.ndarray:
    """Flush float32 denormals to zero, as llvmpipe does for every operation."""
    return np.where(np.abs(x) < _FLT_MIN, _F32(0.0), x).astype(np.float32, copy=False)


def _mul(a, b) -> np.ndarray:
    return _ftz(np.multiply(_ftz(np.asarray(a, np.float32)), _ftz(np.asarray(b, np.float32)),
                            dtype=np.float32))


def _add(a, b) -> np.ndarray:
    return _ftz(np.add(_ftz(np.asarray(a, np.float32)), _ftz(np.asarray(b, np.float32)),
                       dtype=np.float32))


def _quantize(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """composite.frag's quantize(): #{k: num >= t_k * den} by the same binary search."""
    thresholds = srgb_thresholds()
    code = np.zeros(num.shape, np.int64)
    step = 128
    while step:
        candidate = code + step
        code = np.where(num >= _mul(thresholds[candidate], den), candidate, code)
        step //= 2
    return code.astype(np.uint8)


def composite_reference(images: dict[str, np.ndarray], weights: dict[str, float],
                        exposure_stops: float = 0.0, tonemap: str = "clip",
                        mode: str = "display") -> np.ndarray:
    """The composite shader's mapping in numpy (see the module docstring).

    images : component name -> (H, W, 3) float array (any float dtype; cast to
        float32 like an upload); a component not given counts as 0.
    weights : component name -> display weight; a component not named gets 0.
    Returns (H, W, 3) uint8 sRGB codes (mode "display") or float32 linear
    values (mode "linear"), row 0 at the top like the input.
    """
    w = weight_vector(weights)
    scale = exposure_scale(exposure_stops)
    tonemap_index = _check_choice(tonemap, TONEMAPS, "tone-mapping operator")
    mode_index = _check_choice(mode, MODES, "composite mode")
    unknown = sorted(set(images) - set(COMPONENTS))
    if unknown:
        raise ValueError(f"unknown component(s) {', '.join(unknown)}; expected some of "
                         f"{', '.join(COMPONENTS)}")
    shapes = {np.shape(a) for a in images.values()}
    if len(shapes) != 1:
        raise ValueError(f"composite_reference needs one (H, W, 3) shape for every image, "
                         f"got {sorted(shapes) if shapes else 'no images'}")
    shape = shapes.pop()
    if len(shape) != 3 or shape[2] != 3:
        raise ValueError(f"images must be (H, W, 3) arrays, got shape {shape}")

    with np.errstate(over="ignore", invalid="ignore"):  # IEEE overflow and Inf - Inf, as on the GPU
        total = np.zeros(shape, np.float32)
        for i, name in enumerate(COMPONENTS):
            if name not in images:
                continue  # the shader's zero texture (weight 0 as well)
            texel = np.asarray(images[name]).astype(np.float32)  # as Compositor.upload casts
            texel = np.where(np.isfinite(texel), texel, _F32(0.0))
            total = _add(total, _mul(w[i], texel))
        x = _mul(total, scale)
    x = np.where(np.isnan(x), _F32(0.0), x)
    x = np.clip(x, -_FLT_MAX, _FLT_MAX).astype(np.float32)
    if mode_index == 1:
        return x

    if tonemap_index == 1:  # reinhard
        c = np.clip(x, _F32(0.0), _F32(1e30)).astype(np.float32)
        lum = _add(_add(_mul(_LUMINANCE[0], c[..., 0]), _mul(_LUMINANCE[1], c[..., 1])),
                   _mul(_LUMINANCE[2], c[..., 2]))
        num, den = c, np.repeat(_add(_F32(1.0), lum)[..., None], 3, axis=-1)
    elif tonemap_index == 2:  # aces
        c = np.clip(x, _F32(0.0), _F32(64.0)).astype(np.float32)
        num = _mul(c, _add(_mul(_F32(2.51), c), _F32(0.03)))
        den = _add(_mul(c, _add(_mul(_F32(2.43), c), _F32(0.59))), _F32(0.14))
    else:  # clip
        num, den = x, np.ones_like(x)
    return _quantize(num, den)


# ---------------------------------------------------------------- layout

def letterbox(image_w: int, image_h: int, window_w: int, window_h: int) -> tuple[int, int, int, int]:
    """Viewport (x, y, w, h), GL's bottom-left origin, that shows an image_w x image_h
    image as large as fits in the window with its aspect ratio kept (never
    stretched), centred; (0, 0, 0, 0) when the window or the image is empty."""
    iw, ih, ww, wh = (max(int(v), 0) for v in (image_w, image_h, window_w, window_h))
    if 0 in (iw, ih, ww, wh):
        return (0, 0, 0, 0)
    if ww * ih <= wh * iw:  # the window is relatively taller: full width, bars above and below
        w, h = ww, min(wh, (2 * ww * ih + iw) // (2 * iw))
    else:  # relatively wider: full height, bars left and right
        w, h = min(ww, (2 * wh * iw + ih) // (2 * ih)), wh
    return ((ww - w) // 2, (wh - h) // 2, w, h)


# ---------------------------------------------------------------- GL

_PACKAGES = "libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri"


def create_headless_context():
    """A moderngl standalone OpenGL >= 3.3 core context through EGL (no display needed).

    Raises GLUnavailable, with a one-line message naming the Debian/Ubuntu
    packages that provide EGL and Mesa's software renderer, when none can be made.
    """
    try:
        import moderngl
    except ImportError as exc:
        raise GLUnavailable(f"moderngl is not installed ({exc}); "
                            "pip install the project's dependencies") from exc
    try:
        return moderngl.create_standalone_context(backend="egl", require=330)
    except Exception as exc:  # noqa: BLE001 - glcontext raises a bare Exception
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise GLUnavailable(f"no headless OpenGL 3.3 context through EGL ({reason}); "
                            f"on Debian/Ubuntu: apt-get install {_PACKAGES}") from exc


def shader_source(name: str) -> str:
    """The text of ``shaders/<name>``."""
    path = SHADER_DIR / name
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise FileNotFoundError(f"shader {path} is missing ({exc.strerror}); "
                                "is the package installed with its shaders/ data?") from exc


def _gl_rows(a: np.ndarray) -> np.ndarray:
    """numpy images are top row first, GL textures and read-backs bottom row first.

    The only place that convention is handled: on upload and on read-back.
    """
    return a[::-1]


class Compositor:
    """Draws the composite shader with moderngl on a given context.

    Textures (RGBA32F, one per component; a 1x1 zero texture stands in for an
    absent one) and the offscreen targets of :meth:`render` are kept per image
    resolution and re-created only when an upload changes it. Call
    :meth:`release` (or use ``with``) to free the GL objects.
    """

    def __init__(self, ctx) -> None:
        import moderngl

        self._mgl = moderngl
        self.ctx = ctx
        self.program = ctx.program(vertex_shader=shader_source("fullscreen.vert"),
                                   fragment_shader=shader_source("composite.frag"))
        self.program["u_srgb_thresholds"].write(srgb_thresholds().tobytes())
        self.program["u_luminance"].write(_LUMINANCE.tobytes())
        for unit, name in enumerate(COMPONENTS):
            self.program[f"u_{name}"].value = unit
        self.vao = ctx.vertex_array(self.program, [])
        self._zero = ctx.texture((1, 1), 4, np.zeros(4, np.float32).tobytes(), dtype="f4")
        self._zero.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self._size: tuple[int, int] | None = None  # (W, H)
        self._textures: dict[str, object] = {}  # component -> Texture at self._size
        self._staging: np.ndarray | None = None  # (H, W, 4) float32
        self._targets: dict[str, tuple] = {}  # mode -> (Framebuffer, Renderbuffer) at self._size

    # -- state
    @property
    def size(self) -> tuple[int, int] | None:
        """(width, height) of the uploaded images, None before the first upload."""
        return self._size

    @property
    def present(self) -> tuple[str, ...]:
        """Components uploaded at the current size, in COMPONENTS order."""
        return tuple(c for c in COMPONENTS if c in self._textures)

    def _resize(self, size: tuple[int, int]) -> None:
        for framebuffer, renderbuffer in self._targets.values():
            framebuffer.release()
            renderbuffer.release()
        for texture in self._textures.values():
            texture.release()
        self._textures.clear()
        self._targets.clear()
        self._size = size
        self._staging = np.zeros((size[1], size[0], 4), np.float32)

    # -- input
    def upload(self, name: str, array: np.ndarray) -> None:
        """Upload one component. array : (H, W, 3) float, row 0 at the top of the image.

        A size different from the current one re-creates the textures; the other
        components are then absent until uploaded at the new size.
        """
        if name not in COMPONENTS:
            raise ValueError(f"unknown component {name!r}; expected one of {', '.join(COMPONENTS)}")
        a = np.asarray(array)
        if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] < 1 or a.shape[1] < 1:
            raise ValueError(f"component {name}: expected an (H, W, 3) array, got shape {a.shape}")
        if not np.issubdtype(a.dtype, np.floating):
            raise ValueError(f"component {name}: expected a float array, got {a.dtype}")
        size = (a.shape[1], a.shape[0])
        if size != self._size:
            self._resize(size)
        with np.errstate(over="ignore"):  # float64 beyond float32 becomes Inf, then 0 in the shader
            self._staging[..., :3] = _gl_rows(a)
        texture = self._textures.get(name)
        if texture is None:
            texture = self.ctx.texture(size, 4, dtype="f4")
            texture.filter = (self._mgl.NEAREST, self._mgl.NEAREST)
            texture.repeat_x = texture.repeat_y = False
            self._textures[name] = texture
        texture.write(self._staging)

    def clear(self, name: str | None = None) -> None:
        """Mark one component (or all) absent (drawn as 0) and free its texture."""
        if name is not None and name not in COMPONENTS:
            raise ValueError(f"unknown component {name!r}; expected one of {', '.join(COMPONENTS)}")
        names = COMPONENTS if name is None else (name,)
        for n in names:
            texture = self._textures.pop(n, None)
            if texture is not None:
                texture.release()

    # -- output
    def _set_uniforms(self, weights, exposure_stops, tonemap, mode) -> None:
        w = weight_vector(weights)
        for i, name in enumerate(COMPONENTS):
            texture = self._textures.get(name)
            if texture is None:
                w[i] = 0.0
                texture = self._zero
            texture.use(location=i)
        self.program["u_weights"].write(w.tobytes())
        self.program["u_scale"].value = float(exposure_scale(exposure_stops))
        self.program["u_tonemap"].value = _check_choice(tonemap, TONEMAPS, "tone-mapping operator")
        self.program["u_mode"].value = _check_choice(mode, MODES, "composite mode")

    def _draw(self, viewport: tuple[int, int, int, int]) -> None:
        ctx = self.ctx
        ctx.disable(self._mgl.BLEND | self._mgl.DEPTH_TEST | self._mgl.CULL_FACE)
        ctx.viewport = tuple(int(v) for v in viewport)
        self.vao.render(self._mgl.TRIANGLES, vertices=3)

    def _filter(self, filtering: str) -> None:
        f = {"nearest": self._mgl.NEAREST, "linear": self._mgl.LINEAR}.get(filtering)
        if f is None:
            raise ValueError(f"unknown filtering {filtering!r}; expected nearest or linear")
        for texture in self._textures.values():
            texture.filter = (f, f)

    def draw(self, weights: dict[str, float], exposure_stops: float = 0.0, tonemap: str = "clip",
             viewport: tuple[int, int, int, int] | None = None, *, filtering: str = "nearest") -> None:
        """Draw the display composite (tone-mapped sRGB) into the bound framebuffer.

        viewport : (x, y, w, h) in the framebuffer, e.g. from :func:`letterbox`;
            default the image's own size at (0, 0). An empty one draws nothing.
            Only the viewport is written; clearing the bars is the caller's. Leaves
            blending, depth test and face culling disabled. The framebuffer must not
            sRGB-encode again (GL_FRAMEBUFFER_SRGB off, as moderngl leaves it).
        filtering : how a viewport of another size than the image samples the component
            textures: ``nearest`` (texels as blocks) or ``linear`` (bilinear, on linear
            radiance before the tone map, as a scaled-up preview should be).
        """
        if viewport is None:
            viewport = (0, 0, *(self._size or (0, 0)))
        self._filter(filtering)
        self._set_uniforms(weights, exposure_stops, tonemap, "display")
        if viewport[2] > 0 and viewport[3] > 0:
            self._draw(viewport)

    def render(self, weights: dict[str, float], exposure_stops: float = 0.0, tonemap: str = "clip",
               mode: str = "display") -> np.ndarray:
        """Composite at the image's resolution offscreen and read it back.

        Returns (H, W, 3) uint8 sRGB codes (mode "display", RGBA8 target) or float32
        linear values (mode "linear", RGBA32F target), row 0 at the top. The
        previously bound framebuffer is bound again afterwards.
        """
        if self._size is None:
            raise ValueError("Compositor.render: no component has been uploaded yet")
        self._filter("nearest")  # texel for texel
        self._set_uniforms(weights, exposure_stops, tonemap, mode)
        dtype = "f1" if mode == "display" else "f4"
        if mode not in self._targets:
            renderbuffer = self.ctx.renderbuffer(self._size, 4, dtype=dtype)
            self._targets[mode] = (self.ctx.framebuffer([renderbuffer]), renderbuffer)
        target = self._targets[mode][0]
        # Bind the previous framebuffer again afterwards, so that the target is never left
        # bound (moderngl re-binds the bound one after creating objects, which fails once it
        # is released). A fresh standalone context has none: bind framebuffer 0 then.
        previous = self.ctx.fbo or self.ctx.detect_framebuffer(0)
        target.use()
        try:
            self._draw((0, 0, *self._size))
            data = target.read(components=4, dtype=dtype)
        finally:
            previous.use()
        w, h = self._size
        pixels = np.frombuffer(data, np.uint8 if mode == "display" else np.float32).reshape(h, w, 4)
        return np.ascontiguousarray(_gl_rows(pixels)[..., :3])

    def release(self) -> None:
        """Free every GL object the compositor made."""
        self._resize((0, 0))
        self._size = self._staging = None
        for obj in (self._zero, self.vao, self.program):
            obj.release()

    def __enter__(self) -> Compositor:
        return self

    def __exit__(self, *exc) -> None:
        self.release()
