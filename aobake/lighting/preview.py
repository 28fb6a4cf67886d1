"""``aobake preview``: the mesh rendered three ways, side by side in one PNG.

Panels, left to right, each the radiance leaving a white Lambertian surface:

1. constant ambient: the environment's mean radiance, no occlusion (a flat silhouette:
   what a constant ambient term gives);
2. AO: the same constant ambient times the baked accessibility A;
3. environment lighting: A * E(bent) / pi with E the order-2 SH irradiance of the
   environment (``lighting/light.py``), the bent normal's approximation.

Primary rays go through ``Tracer.intersect``; a hit's triangle and barycentrics give its UV,
where the baked AO and bent-normal textures are read bilinearly (repeat addressing; the
textures are padded over their whole background first so chart borders never bleed).
The camera looks at the centre of the mesh's bounding sphere (box centre, farthest vertex)
from the direction (azimuth, elevation) about the up axis, a perspective camera with a 30
degree field of view along the image's shorter side, placed so the bounding sphere fills
1 / 1.1 of that view: every view of every mesh is framed with a margin, at any scale.
View direction, for ``up="y"``: azimuth 0 looks from +Z towards -Z, 90 from +X; elevation
90 looks straight down. For ``up="z"``: azimuth 0 looks from -Y towards +Y, 90 from +X.

All three panels share one exposure, chosen so the third panel's mean luminance shows as
50 % (linear; brighter values clip at white); values are then sRGB-encoded (a preview is
for eyes, unlike the baked maps, which stay linear). Each pixel
averages ``supersample`` x ``supersample`` rays; alpha is the fraction that hit the mesh
(transparent background), or the background colour is blended in. The same input gives
the same bytes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from aobake.formats.images import LUMINANCE, bilinear_repeat
from aobake.lighting.envlight import EnvMap, irradiance, map_to_object

FOV_DEGREES = 30.0
MARGIN = 1.1


@dataclass
class Camera:
    """A pinhole camera in world coordinates; pixel (x, y) has x to the right, y down."""

    position: np.ndarray  # (3,) float64
    forward: np.ndarray
    right: np.ndarray
    up: np.ndarray
    tan_half: tuple[float, float]  # (x, y)
    size: tuple[int, int]  # (W, H)

    @classmethod
    def framing(cls, centre, radius: float, azimuth: float, elevation: float, up: str, size: tuple[int, int],
                fov: float = FOV_DEGREES, margin: float = MARGIN) -> "Camera":
        """Look at the sphere (centre, radius) from (azimuth, elevation) degrees so that it fits
        the view with ``margin``. fov: full angle along the image's shorter side."""
        w, h = size
        el = math.radians(max(-90.0, min(90.0, elevation)))
        az = math.radians(azimuth)
        R = map_to_object(up)  # y-up "map space" -> object space
        d = R @ np.array([math.sin(az) * math.cos(el), math.sin(el), math.cos(az) * math.cos(el)])
        right = R @ np.array([math.cos(az), 0.0, -math.sin(az)])
        forward = -d
        cam_up = np.cross(right, forward)
        t = math.tan(math.radians(fov) / 2.0)
        tan_half = (t * w / min(w, h), t * h / min(w, h))
        half_min = math.atan(t)
        radius = float(radius) if radius > 0 and math.isfinite(radius) else 1.0
        dist = radius * margin / math.sin(half_min)
        position = np.asarray(centre, dtype=np.float64) + dist * d
        return cls(position, forward, right, cam_up, tan_half, (int(w), int(h)))

    def directions(self, supersample: int = 1) -> np.ndarray:
        """(H*s, W*s, 3) float64 unit directions through the sub-pixel centres (row-major)."""
        w, h = self.size
        s = supersample
        xs = (2.0 * (np.arange(w * s) + 0.5) / (w * s) - 1.0) * self.tan_half[0]
        ys = (1.0 - 2.0 * (np.arange(h * s) + 0.5) / (h * s)) * self.tan_half[1]
        d = (self.forward[None, None] + xs[None, :, None] * self.right[None, None]
             + ys[:, None, None] * self.up[None, None])
        return d / np.linalg.norm(d, axis=2, keepdims=True)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(k, 2) pixel coordinates (x, y; continuous, pixel centres at +0.5) and (k,) depth."""
        p = np.asarray(points, dtype=np.float64) - self.position
        z = p @ self.forward
        x = (p @ self.right) / z / self.tan_half[0]
        y = (p @ self.up) / z / self.tan_half[1]
        w, h = self.size
        return np.stack([(x + 1.0) * 0.5 * w, (1.0 - y) * 0.5 * h], axis=1), z


def bounding_sphere(positions: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre (the box centre) and radius (the farthest point) of a sphere holding every point."""
    lo, hi = positions.min(axis=0), positions.max(axis=0)
    centre = 0.5 * (lo + hi)
    return centre, float(np.sqrt(np.max(np.sum((positions - centre) ** 2, axis=1))))


@dataclass
class Preview:
    """rgba : (H, 3W, 4) uint8 (or (H, 3W, 3) with a background colour), the PNG's pixels.
    linear : (3, H, W, 3) float64 panels before exposure (pixel averages over hit rays).
    alpha : (H, W) coverage.  camera : the camera.  exposure : the linear value mapped to 1."""

    rgba: np.ndarray
    linear: np.ndarray
    alpha: np.ndarray
    camera: Camera
    exposure: float

    def save(self, path, text: dict | None = None) -> None:
        from aobake.formats.png import write_png

        write_png(path, self.rgba, text=text)


def texture_images(maps) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) AO and (H, W, 3) object-space bent images of ``light.BakedMaps``, the whole
    background filled from the nearest baked texel."""
    from aobake.core.dilate import pad

    h, w = maps.shape
    ao = np.ones(h * w)
    ao[maps.index] = maps.ao
    bent = np.zeros((h * w, 3))
    bent[maps.index] = maps.bent
    images = {"ao": ao.reshape(h, w), "bent": bent.reshape(h, w, 3)}
    pad(images, maps.mask, None)
    return images["ao"], images["bent"]


def render(maps, env: EnvMap, view=(30.0, 20.0), size=(512, 512), supersample: int = 2,
           background=None, up: str | None = None) -> Preview:
    """Render the three panels of ``maps`` (``light.BakedMaps``) lit by ``env``.

    view : (azimuth, elevation) degrees.  size : (W, H) of one panel.
    background : None (transparent) or an RGB triple in [0, 1] (display values).
    up : the camera's up axis; default the environment's.
    """
    from aobake.trace import LocalFrame, Tracer

    mesh = maps.mesh
    w, h = int(size[0]), int(size[1])
    s = int(supersample)
    if w < 1 or h < 1 or s < 1:
        raise ValueError(f"size and supersample must be positive, got {size}, {supersample}")
    used = mesh.positions[np.unique(mesh.faces)]
    centre, radius = bounding_sphere(used)
    camera = Camera.framing(centre, radius, float(view[0]), float(view[1]), up or env.up, (w, h))
    frame = LocalFrame.fit(used)
    tracer = Tracer(frame.to_local(mesh.positions), mesh.faces)
    dirs = camera.directions(s).reshape(-1, 3)
    origin = frame.to_local(camera.position[None])[0]
    origins = np.ascontiguousarray(np.broadcast_to(origin, dirs.shape), dtype=np.float32)
    hits = tracer.intersect(origins, np.ascontiguousarray(dirs, dtype=np.float32), math.inf)
    hit = hits.prim >= 0
    prim = hits.prim[hit]
    bary = np.stack([1.0 - hits.u[hit] - hits.v[hit], hits.u[hit], hits.v[hit]], axis=1).astype(np.float64)
    uv = np.einsum("kc,kcj->kj", bary, mesh.uv[mesh.faces[prim]])
    ao_img, bent_img = texture_images(maps)
    a = np.clip(bilinear_repeat(ao_img, uv), 0.0, 1.0)
    b = bilinear_repeat(bent_img, uv)
    length = np.linalg.norm(b, axis=1, keepdims=True)
    b = np.where(length > 1e-12, b / np.where(length > 1e-12, length, 1.0), 0.0)
    mean = env.mean_radiance()
    n = len(dirs)
    panels = np.zeros((3, n, 3))
    panels[0, hit] = mean
    panels[1, hit] = a[:, None] * mean
    panels[2, hit] = a[:, None] * irradiance(env.sh(), b) / math.pi
    # Average the sub-pixels: colour over the rays that hit, coverage as alpha.
    hits_px = hit.reshape(h, s, w, s).sum(axis=(1, 3)).astype(np.float64)
    sums = panels.reshape(3, h, s, w, s, 3).sum(axis=(2, 4))
    alpha = hits_px / (s * s)
    linear = sums / np.maximum(hits_px, 1.0)[None, :, :, None]
    covered = alpha > 0
    lum3 = linear[2][covered] @ LUMINANCE
    # One exposure for all panels: the third panel's mean luminance shows as 50 % (linear).
    white = max(2.0 * float(lum3.mean() if lum3.size else mean @ LUMINANCE), 1e-12)
    display = _srgb(np.clip(linear / white, 0.0, 1.0))
    if background is None:
        rgba = np.concatenate([display, np.broadcast_to(alpha[None, :, :, None], (3, h, w, 1))], axis=3)
    else:
        bg = np.asarray(background, dtype=np.float64).reshape(1, 1, 1, 3)
        rgba = display * alpha[None, :, :, None] + bg * (1.0 - alpha[None, :, :, None])
    codes = np.clip(np.rint(rgba * 255.0), 0, 255).astype(np.uint8)
    out = np.concatenate(list(codes), axis=1)  # panels side by side: (H, 3W, C)
    return Preview(out, linear, alpha, camera, white)


def _srgb(x: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> sRGB-encoded [0, 1] (IEC 61966-2-1)."""
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.maximum(x, 0.0031308), 1.0 / 2.4) - 0.055)


def parse_view(text: str) -> tuple[float, float]:
    """``"AZ,EL"`` in degrees -> (azimuth, elevation); ValueError when malformed."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 2:
        raise ValueError(f"{text!r}: give azimuth,elevation in degrees, e.g. 30,20")
    az, el = float(parts[0]), float(parts[1])
    if not (math.isfinite(az) and math.isfinite(el)) or not -90.0 <= el <= 90.0:
        raise ValueError(f"{text!r}: the elevation must be between -90 and 90 degrees")
    return az, el


def parse_size(text: str) -> tuple[int, int]:
    """``"WxH"`` -> (W, H); ValueError when malformed."""
    parts = str(text).lower().split("x")
    if len(parts) != 2:
        raise ValueError(f"{text!r}: give the panel size as WxH, e.g. 512x512")
    w, h = int(parts[0]), int(parts[1])
    if not (1 <= w <= 8192 and 1 <= h <= 8192):
        raise ValueError(f"{text!r}: width and height must be 1 to 8192 pixels")
    return w, h


def parse_background(text: str):
    """``"transparent"`` -> None; ``"R,G,B"`` (0..1) or ``"#rrggbb"`` -> a triple."""
    t = str(text).strip().lower()
    if t in ("transparent", "none"):
        return None
    if t.startswith("#") and len(t) == 7:
        return tuple(int(t[i:i + 2], 16) / 255.0 for i in (1, 3, 5))
    parts = [float(p) for p in t.split(",")]
    if len(parts) != 3 or not all(0.0 <= p <= 1.0 for p in parts):
        raise ValueError(f"{text!r}: give 'transparent', '#rrggbb' or R,G,B in 0..1")
    return tuple(parts)
