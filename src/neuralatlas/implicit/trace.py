"""A batched sphere tracer on the CPU: renders of implicit surfaces with diffuse and normal mapping.

Everything happens in the unit-ball frame of the surface (the shape fits
in the unit ball). :func:`frame_camera` places a pinhole camera on a sphere
around it (azimuth about +y, elevation above the xz plane) at a distance
that frames the unit ball. :func:`sphere_trace` marches every ray from its
entry into the ball, compacting the active rays each step. Shading is
Lambertian with a light near the camera, using the normal ∇f/|∇f| of the
SDF network, optionally perturbed by a tangent-space normal map whose
tangent frame (∂p/∂u, ∂p/∂v) comes from the Jacobian of the UV network.

:func:`render_mesh` renders the textured *input* mesh with the same
camera and shading (sphere tracing its exact unsigned distance), the
reference of the PSNR figures.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
import torch

from ..errors import NeuralAtlasError

__all__ = ["Camera", "frame_camera", "sphere_trace", "RenderResult", "render", "render_mesh", "psnr",
           "check_image", "MODES"]

MODES = ("ours", "overfit_color", "single_uv", "normals", "shape")
BACKGROUND = 1.0


@dataclass
class Camera:
    """A pinhole camera: eye, target, up (3,) each; vertical field of view in degrees; image size."""

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov: float
    width: int
    height: int

    def rays(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Origins (H·W, 3) and unit directions (H·W, 3), row-major from the top-left pixel."""
        fwd = self.target - self.eye
        fwd = fwd / np.linalg.norm(fwd)
        right = np.cross(fwd, self.up)
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        h = math.tan(math.radians(self.fov) / 2)
        w = h * self.width / self.height
        xs = ((np.arange(self.width) + 0.5) / self.width * 2 - 1) * w
        ys = (1 - (np.arange(self.height) + 0.5) / self.height * 2) * h
        X, Y = np.meshgrid(xs, ys, indexing="xy")
        d = fwd[None] + X.reshape(-1, 1) * right[None] + Y.reshape(-1, 1) * up[None]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = np.broadcast_to(self.eye, d.shape)
        return torch.from_numpy(np.ascontiguousarray(o, dtype=np.float32)), torch.from_numpy(d.astype(np.float32))

    def light(self) -> np.ndarray:
        """Unit direction towards the light: from the camera, a little up and to the left."""
        fwd = (self.target - self.eye) / np.linalg.norm(self.target - self.eye)
        right = np.cross(fwd, self.up)
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        l = -fwd + 0.5 * up - 0.3 * right
        return l / np.linalg.norm(l)


def frame_camera(*, azimuth: float = 30.0, elevation: float = 15.0, size=(512, 512), fov: float = 30.0,
                 radius: float = 1.0, center=(0.0, 0.0, 0.0)) -> Camera:
    """A camera looking at ``center`` from (azimuth, elevation) degrees, framing a ball of ``radius``."""
    az, el = math.radians(azimuth), math.radians(elevation)
    half = math.atan(math.tan(math.radians(fov) / 2) * min(1.0, size[0] / size[1]))
    d = radius / math.sin(half) * 1.02
    c = np.asarray(center, dtype=np.float64)
    eye = c + d * np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
    return Camera(eye=eye, target=c, up=np.array([0.0, 1.0, 0.0]), fov=fov, width=int(size[0]), height=int(size[1]))


def sphere_trace(f: Callable[[torch.Tensor], torch.Tensor], origins: torch.Tensor, dirs: torch.Tensor, *,
                 radius: float = 1.05, eps: float = 5e-4, max_steps: int = 96, step_scale: float = 0.9,
                 chunk: int = 1 << 18) -> tuple[torch.Tensor, torch.Tensor, int]:
    """March rays (N, 3), (N, 3) through the ball of ``radius`` until |f| < eps.

    Returns t (N,) (the ray parameter of the hit), hit (N,) bool and the number of steps taken.
    f maps (M, 3) points to (M,) signed (or unsigned) distances; ``step_scale`` < 1 guards
    against networks that are not exactly 1-Lipschitz.
    """
    n = origins.shape[0]
    b = (origins * dirs).sum(-1)
    c = (origins * origins).sum(-1) - radius ** 2
    disc = b * b - c
    inside = disc > 0
    sq = torch.sqrt(disc.clamp_min(0))
    t = (-b - sq).clamp_min(0)
    t_far = -b + sq
    hit = torch.zeros(n, dtype=torch.bool, device=origins.device)
    active = torch.nonzero(inside).squeeze(1)
    steps = 0
    last = torch.full((n,), float("inf"), device=origins.device)
    with torch.no_grad():
        for steps in range(1, max_steps + 1):
            if active.numel() == 0:
                break
            p = origins[active] + t[active, None] * dirs[active]
            d = torch.cat([f(p[i:i + chunk]) for i in range(0, p.shape[0], chunk)])
            last[active] = d.abs()
            done = d.abs() < eps
            hit[active[done]] = True
            t[active] += torch.where(done, torch.zeros_like(d), step_scale * d)
            keep = ~done & (t[active] < t_far[active])
            active = active[keep]
    # rays out of steps but very close count as hits
    near = (last < 4 * eps) & ~hit & (t < t_far)
    hit |= near
    return t, hit, steps


@dataclass
class RenderResult:
    """image (H, W, 3) uint8; hit (H, W) bool; uv (H, W, 2) (NaN off the surface or in colour mode);
    chart (H, W) int (−1 off the surface); normal (H, W, 3); seconds; steps."""

    image: np.ndarray
    hit: np.ndarray
    uv: np.ndarray
    chart: np.ndarray
    normal: np.ndarray
    seconds: float
    steps: int


def check_image(img, *, what: str = "texture") -> np.ndarray:
    """An (H, W, 3|4) uint8 image array, or raise NeuralAtlasError with one line."""
    a = np.asarray(img)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] not in (3, 4) or min(a.shape[:2]) < 2:
        raise NeuralAtlasError(f"the {what} must be an RGB(A) image of at least 2 × 2 pixels, "
                               f"got an array of shape {a.shape} and dtype {a.dtype}")
    return a


def _gradient(fn, p: torch.Tensor, chunk: int = 65536) -> torch.Tensor:
    out = []
    for i in range(0, p.shape[0], chunk):
        q = p[i:i + chunk].detach().requires_grad_(True)
        with torch.enable_grad():
            y = fn(q)
            (g,) = torch.autograd.grad(y.sum(), q)
        out.append(g)
    return torch.cat(out) if out else torch.zeros(0, 3, device=p.device)


def _tangent_frames(uv_net, p: torch.Tensor, chart: torch.Tensor, n: torch.Tensor, chunk: int = 32768):
    """∂p/∂u, ∂p/∂v (M, 3) each on the tangent plane with normal n, from the UV net's Jacobian."""
    Pu, Pv = [], []
    for i in range(0, p.shape[0], chunk):
        q = p[i:i + chunk].detach().requires_grad_(True)
        c = chart[i:i + chunk]
        with torch.enable_grad():
            uv = uv_net(q, c)
            (gu,) = torch.autograd.grad(uv[:, 0].sum(), q, retain_graph=True)
            (gv,) = torch.autograd.grad(uv[:, 1].sum(), q)
        nn_ = n[i:i + chunk]
        a = torch.where((nn_[:, :1].abs() < 0.9), torch.tensor([[1.0, 0, 0]], device=p.device),
                        torch.tensor([[0, 1.0, 0]], device=p.device))
        e1 = torch.nn.functional.normalize(a - (a * nn_).sum(-1, keepdim=True) * nn_, dim=-1)
        e2 = torch.cross(nn_, e1, dim=-1)
        A = torch.stack([torch.stack([(gu * e1).sum(-1), (gu * e2).sum(-1)], -1),
                         torch.stack([(gv * e1).sum(-1), (gv * e2).sum(-1)], -1)], -2)     # (M, 2, 2)
        det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
        det = torch.where(det.abs() < 1e-12, torch.full_like(det, 1e-12), det)
        inv = torch.stack([torch.stack([A[:, 1, 1], -A[:, 0, 1]], -1),
                           torch.stack([-A[:, 1, 0], A[:, 0, 0]], -1)], -2) / det[:, None, None]
        Pu.append(e1 * inv[:, 0, 0, None] + e2 * inv[:, 1, 0, None])
        Pv.append(e1 * inv[:, 0, 1, None] + e2 * inv[:, 1, 1, None])
    if not Pu:
        return torch.zeros(0, 3, device=p.device), torch.zeros(0, 3, device=p.device)
    return torch.cat(Pu), torch.cat(Pv)


def perturb_normals(n: torch.Tensor, Pu: torch.Tensor, Pv: torch.Tensor, ts: torch.Tensor) -> torch.Tensor:
    """Apply tangent-space normals ts (M, 3) (x along ∂p/∂u, y along ∂p/∂v, z along n) to normals n (M, 3).

    The frame is Gram–Schmidt on (n, ∂p/∂u) with the bitangent n × T flipped to the side of ∂p/∂v,
    the same convention :func:`neuralatlas.implicit.bake.bake_normal_map` encodes with.
    """
    T = torch.nn.functional.normalize(Pu - (Pu * n).sum(-1, keepdim=True) * n, dim=-1)
    B = torch.cross(n, T, dim=-1)
    B = B * torch.sign((B * Pv).sum(-1, keepdim=True) + 1e-20)
    return torch.nn.functional.normalize(ts[:, :1] * T + ts[:, 1:2] * B + ts[:, 2:3] * n, dim=-1)


def _shade(albedo: torch.Tensor, n: torch.Tensor, light: np.ndarray) -> torch.Tensor:
    l = torch.from_numpy(light.astype(np.float32)).to(albedo.device)
    return albedo * (0.25 + 0.75 * (n @ l).clamp_min(0))[:, None]


def _finish(camera: Camera, hit: torch.Tensor, colors: torch.Tensor, uv, chart, normal, seconds, steps):
    cpu = lambda x: None if x is None else x.cpu()   # noqa: E731
    hit, colors, uv, chart, normal = cpu(hit), cpu(colors), cpu(uv), cpu(chart), cpu(normal)
    H, W = camera.height, camera.width
    img = torch.full((H * W, 3), BACKGROUND)
    img[hit] = colors.clamp(0, 1)
    uv_img = torch.full((H * W, 2), float("nan"))
    ch_img = torch.full((H * W,), -1, dtype=torch.int64)
    n_img = torch.zeros(H * W, 3)
    if uv is not None:
        uv_img[hit] = uv
    if chart is not None:
        ch_img[hit] = chart
    n_img[hit] = normal
    return RenderResult(image=(img.reshape(H, W, 3).numpy() * 255 + 0.5).astype(np.uint8),
                        hit=hit.reshape(H, W).numpy(), uv=uv_img.reshape(H, W, 2).numpy(),
                        chart=ch_img.reshape(H, W).numpy(), normal=n_img.reshape(H, W, 3).numpy(),
                        seconds=seconds, steps=steps)


def render(surface, *, camera: Optional[Camera] = None, view=(30.0, 15.0), size=(512, 512),
           texture: Optional[np.ndarray] = None, normal_map: Optional[np.ndarray] = None, mode: str = "ours",
           threads: Optional[int] = None, device="cpu") -> RenderResult:
    """Sphere-trace an :class:`~neuralatlas.implicit.model.ImplicitSurface`.

    Parameters
    ----------
    camera : a :class:`Camera` in the unit-ball frame, or ``view`` = (azimuth, elevation) degrees and ``size`` = (W, H).
    texture : (H, W, C) uint8 image replacing the surface's texture (texture editing: no retraining).
    normal_map : (H, W, 3) uint8 tangent-space normal map (rgb = (n + 1)/2) in the same atlas.
    mode : "ours" (texture at the uv of classifier + UV net), "single_uv" and "overfit_color" (baselines),
        "normals" (normal-shaded albedo 1), "shape" (grey).
    device : str or torch.device to trace on ("cpu" default, "cuda", "auto"; :func:`neuralatlas.device.resolve_device`).
        The surface's networks are copied there; the result is on the CPU.
    """
    from ..device import resolve_device

    from .model import torch_threads
    from .uv import default_texture, texture_lookup

    if mode not in MODES:
        raise NeuralAtlasError(f"unknown render mode {mode!r}; choose one of {', '.join(MODES)}")
    need = {"ours": ("classifier", "uv"), "single_uv": ("single_uv",), "overfit_color": ("color",)}.get(mode, ())
    for k in need:
        if k not in surface.networks:
            raise NeuralAtlasError(f"this implicit surface has no {k!r} network (fitted without baselines?)")
    if camera is None:
        camera = frame_camera(azimuth=view[0], elevation=view[1], size=size)
    tex = check_image(texture) if texture is not None else surface.texture
    if tex is None:
        tex = default_texture()
    tex_t = torch.from_numpy(np.ascontiguousarray(tex[..., :3])).float() / 255.0
    nmap_t = None
    if normal_map is not None:
        nmap_t = torch.from_numpy(np.ascontiguousarray(check_image(normal_map, what="normal map")[..., :3])).float()
        nmap_t = nmap_t / 255.0 * 2 - 1
    dev = resolve_device(device)
    nets = surface.networks
    if dev.type != "cpu":
        import copy

        nets = {k: copy.deepcopy(v).to(dev) for k, v in nets.items()}
        tex_t = tex_t.to(dev)
        nmap_t = None if nmap_t is None else nmap_t.to(dev)
    sdf = nets["sdf"]
    t0 = time.perf_counter()
    with torch_threads(threads):
        o, d = camera.rays()
        o, d = o.to(dev), d.to(dev)
        t, hit, steps = sphere_trace(sdf, o, d)
        p = o[hit] + t[hit, None] * d[hit]
        n = torch.nn.functional.normalize(_gradient(sdf, p), dim=-1)
        uv = chart = None
        with torch.no_grad():
            if mode == "ours":
                from .uv import predict_uv

                chart, uv = predict_uv(nets["classifier"], nets["uv"], p)
                albedo = texture_lookup(tex_t, uv)
            elif mode == "single_uv":
                uv = nets["single_uv"](p)
                albedo = texture_lookup(tex_t, uv)
            elif mode == "overfit_color":
                albedo = nets["color"](p).clamp(0, 1)
            elif mode == "normals":
                albedo = 0.5 * (n + 1)
            else:
                albedo = torch.full((p.shape[0], 3), 0.8, device=p.device)
        if nmap_t is not None:
            if mode != "ours":
                raise NeuralAtlasError("normal mapping needs the UV map (mode 'ours')")
            Pu, Pv = _tangent_frames(nets["uv"], p, chart, n)
            n = perturb_normals(n, Pu, Pv, texture_lookup(nmap_t, uv) if p.shape[0] else torch.zeros(0, 3, device=p.device))
        col = albedo if mode == "normals" else _shade(albedo, n, camera.light())
    return _finish(camera, hit, col, uv, chart, n, time.perf_counter() - t0, steps)


def render_mesh(V: np.ndarray, F: np.ndarray, FUV: Optional[np.ndarray], texture: Optional[np.ndarray],
                camera: Camera, *, eps: float = 5e-4, max_steps: int = 160) -> RenderResult:
    """The textured mesh (unit-ball frame) seen by ``camera`` with the shading of :func:`render`.

    Sphere traces the exact unsigned distance to the mesh; normals are the
    interpolated vertex normals, colours the texture at the interpolated uv.
    """
    import igl

    from .uv import closest_surface, texture_lookup

    t0 = time.perf_counter()
    Vd = np.ascontiguousarray(V, dtype=np.float64)
    Fi = np.ascontiguousarray(F, dtype=np.int64)

    def dist(p):
        d2, _, _ = igl.point_mesh_squared_distance(p.numpy().astype(np.float64), Vd, Fi)
        return torch.from_numpy(np.sqrt(d2).astype(np.float32))

    o, d = camera.rays()
    t, hit, steps = sphere_trace(dist, o, d, eps=eps, max_steps=max_steps, step_scale=1.0)
    p = (o[hit] + t[hit, None] * d[hit]).numpy()
    faces, bary = closest_surface(p, Vd, Fi)
    VN = igl.per_vertex_normals(Vd, Fi)
    n = torch.nn.functional.normalize(torch.from_numpy(np.einsum("nk,nkd->nd", bary, VN[Fi[faces]]).astype(np.float32)),
                                      dim=-1)
    # face the camera (an open or inconsistently oriented mesh)
    flip = (n * d[hit]).sum(-1) > 0
    n[flip] = -n[flip]
    uv = None
    if FUV is not None and texture is not None:
        uv = torch.from_numpy(np.einsum("nk,nkd->nd", bary, FUV[faces]).astype(np.float32))
        albedo = texture_lookup(check_image(texture), uv)
    else:
        albedo = torch.full((p.shape[0], 3), 0.8)
    col = _shade(albedo, n, camera.light())
    return _finish(camera, hit, col, uv, None, n, time.perf_counter() - t0, steps)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio (dB) of two uint8 images of the same shape."""
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * math.log10(255.0 ** 2 / mse)
