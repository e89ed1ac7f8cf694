"""Jacobians of pointwise neural maps f: (N, 2) → (N, n) and surface normals.

A *neural map* is any torch callable applied point by point: row i of
``f(uv)`` depends only on row i of ``uv``. That is what makes the batched
derivatives below exact (one JVP per input direction, or one VJP of the
summed outputs per output component).

Convention: ``J[i, k, j] = ∂f_k/∂uv_j`` at point i, so ``J: (N, n, 2)`` and
its columns are ``J[:, :, 0] = ∂f/∂u`` and ``J[:, :, 1] = ∂f/∂v``.

Forward-mode support (torch 2.13, checked by ``tests/diffgeo``):

* ``nn.Linear``, ``nn.Softplus``, ``nn.SiLU`` (and tanh, elementwise maths,
  concatenation, indexing) support forward-mode AD *and* reverse-over-forward,
  i.e. the JVP tangents can be back-propagated to the parameters.
* ``F.grid_sample`` (``grid_sampler_2d``; bilinear, ``align_corners=True``,
  ``padding_mode="border"``) has **no forward-mode formula**: both
  ``torch.autograd.forward_ad`` and ``torch.func.jvp`` raise
  ``NotImplementedError``. Its double backward does work (``gradgradcheck``
  passes, also w.r.t. the sampling coordinates), so ``method="backward"`` is
  correct for grid models; ``method="auto"`` falls back to it.
* Cost on CPU (2 threads, paper-size residual MLP, N = 4096, J plus a
  backward pass of a loss on J): vmapped ``torch.func.jvp`` ≈ reverse mode
  (within ~10 %); a dual-number pass over the stacked batch [uv; uv] is ~1.4×
  slower because it computes the primal twice, so it is not used.
"""
from __future__ import annotations

import logging
import warnings
import weakref
from typing import Callable

import torch
from torch import Tensor
from torch.func import jvp, vmap

__all__ = ["jacobian", "normals", "JACOBIAN_METHODS"]

log = logging.getLogger(__name__)

#: Accepted values of ``jacobian(..., method=...)``.
JACOBIAN_METHODS = ("forward", "backward", "finite_difference", "auto")

Map = Callable[[Tensor], Tensor]

# method="auto": remembers, per callable (weakly), which mode worked.
_AUTO_CHOICE: "weakref.WeakKeyDictionary[object, str]" = weakref.WeakKeyDictionary()


def _check_uv(uv: Tensor) -> None:
    if not isinstance(uv, Tensor) or uv.dim() != 2 or uv.shape[1] != 2:
        shape = tuple(uv.shape) if isinstance(uv, Tensor) else type(uv).__name__
        raise ValueError(f"uv must be a tensor of shape (N, 2), got {shape}")
    if not uv.is_floating_point():
        raise ValueError(f"uv must be floating point, got {uv.dtype}")


def _check_out(y: Tensor, N: int) -> None:
    if not isinstance(y, Tensor) or y.dim() != 2 or y.shape[0] != N:
        shape = tuple(y.shape) if isinstance(y, Tensor) else type(y).__name__
        raise ValueError(f"the map must return a tensor of shape ({N}, n), got {shape}")


def _is_forward_ad_unsupported(err: BaseException) -> bool:
    """Errors meaning "this map cannot go through forward mode" (missing JVP formula, vmap limits)."""
    if isinstance(err, NotImplementedError):
        return True
    msg = str(err).lower()
    keys = ("forward ad", "forward-mode", "forward mode", "vmap", "batching rule", "batched tensor")
    return isinstance(err, RuntimeError) and any(k in msg for k in keys)


_FORWARD_WARM = False


def _jacobian_forward(f: Map, uv: Tensor, create_graph: bool) -> tuple[Tensor, Tensor]:
    """Two JVPs, ``J e_u`` and ``J e_v``: ``torch.func.jvp`` vmapped over the two tangents.

    The primal pass is shared by both tangents (vmap batches only the tangent), which
    makes this ~1.4× faster than a dual-number pass over the stacked batch [uv; uv].
    """
    N = uv.shape[0]
    tangents = torch.eye(2, dtype=uv.dtype, device=uv.device)[:, None, :].expand(2, N, 2)

    def one_jvp(t: Tensor) -> tuple[Tensor, Tensor]:
        return jvp(f, (uv,), (t,))

    global _FORWARD_WARM
    grad_ctx = torch.enable_grad() if create_graph else torch.no_grad()
    with grad_ctx:
        if _FORWARD_WARM:
            y, t = vmap(one_jvp, out_dims=(None, 0), randomness="same")(tangents)
        else:
            # torch's first forward-mode call scripts its JVP decompositions and warns that
            # torch.jit.script is deprecated; that says nothing about the caller's code.
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=r".*torch\.jit\.script.*deprecated",
                                        category=DeprecationWarning)
                y, t = vmap(one_jvp, out_dims=(None, 0), randomness="same")(tangents)
            _FORWARD_WARM = True
    _check_out(y, N)
    J = t.permute(1, 2, 0)  # (2, N, n) → (N, n, 2)
    if not create_graph:
        y, J = y.detach(), J.detach()
    return y, J


def _jacobian_backward(f: Map, uv: Tensor, create_graph: bool) -> tuple[Tensor, Tensor]:
    """n reverse passes: ∇_uv Σ_i f_k(uv_i) = row k of every J_i, because f is pointwise."""
    N = uv.shape[0]
    with torch.enable_grad():
        x = uv if uv.requires_grad else uv.detach().requires_grad_(True)
        y = f(x)
        _check_out(y, N)
        n = y.shape[1]
        if not y.requires_grad:
            rows = [torch.zeros_like(x) for _ in range(n)]
        else:
            rows = []
            for k in range(n):
                (g,) = torch.autograd.grad(
                    y[:, k].sum(), x,
                    create_graph=create_graph,
                    retain_graph=create_graph or k < n - 1,
                    allow_unused=True,
                    materialize_grads=True,
                )
                rows.append(g)
    J = torch.stack(rows, dim=1)  # (N, n, 2)
    if not create_graph:
        y, J = y.detach(), J.detach()
    return y, J


def _jacobian_fd(f: Map, uv: Tensor, create_graph: bool, step: float | None) -> tuple[Tensor, Tensor]:
    """Central differences (f(uv + h e_j) − f(uv − h e_j)) / 2h, the point and its 4 shifts in one call of f (5N rows)."""
    N = uv.shape[0]
    if step is None:
        step = float(torch.finfo(uv.dtype).eps) ** (1.0 / 3.0)  # ~6e-6 in float64, ~5e-3 in float32
    if step <= 0:
        raise ValueError(f"step must be positive, got {step}")
    e = torch.eye(2, dtype=uv.dtype, device=uv.device) * step
    grad_ctx = torch.enable_grad() if create_graph else torch.no_grad()
    with grad_ctx:
        x = torch.cat((uv, uv + e[0], uv - e[0], uv + e[1], uv - e[1]), dim=0)
        out = f(x)
        _check_out(out, 5 * N)
        y, pu, mu, pv, mv = out.split(N, dim=0)
        J = torch.stack(((pu - mu) / (2 * step), (pv - mv) / (2 * step)), dim=-1)
    return y, J


def jacobian(
    f: Map,
    uv: Tensor,
    *,
    method: str = "forward",
    create_graph: bool = True,
    step: float | None = None,
) -> tuple[Tensor, Tensor]:
    """Values and Jacobians of a pointwise map at a batch of points.

    Shapes: ``uv: (N, 2)`` → ``values: (N, n)``, ``J: (N, n, 2)`` with
    ``J[i, k, j] = ∂f_k/∂uv_j (uv_i)``; the columns of ``J[i]`` are ∂f/∂u, ∂f/∂v.

    Methods:

    * ``"forward"``: forward-mode AD, two JVPs ``J e_u`` and ``J e_v``
      (``torch.func.jvp`` vmapped over the two tangents, so the primal pass is
      shared). The tangents stay on the autograd tape, so a loss on J
      back-propagates to the parameters captured in ``f`` (reverse-over-forward)
      and to ``uv`` itself when it requires grad. Raises
      ``NotImplementedError`` if an op in ``f`` has no forward-mode formula
      (e.g. ``F.grid_sample``). ``f`` must be vmap-compatible over the tangent
      (no ``.item()`` on tangent-dependent values, no in-place writes to
      ``uv``); random ops use the same randomness for both tangents.
    * ``"backward"``: ``n`` calls of ``torch.autograd.grad(f(uv)[:, k].sum(), uv)``;
      the gradient of the sum is row k of every J_i because f is pointwise.
      With ``create_graph=True`` the result is differentiable (double backward).
    * ``"finite_difference"``: central differences with step ``step``
      (default ``eps(dtype)^(1/3)``); for testing. Error O(step²).
    * ``"auto"``: ``"forward"``, falling back to ``"backward"`` when forward
      mode is not implemented for some op of ``f``; the choice is remembered
      per callable (weakly referenced), so the failed attempt happens once.

    ``create_graph=True`` (default) builds the graph needed to differentiate
    ``values`` and ``J`` (w.r.t. the parameters of ``f`` and ``uv``), even under
    an enclosing ``torch.no_grad()``. With ``False`` both are returned detached.

    ``uv`` may itself be the output of another differentiable map (e.g.
    ``h(p)``): then J is the Jacobian w.r.t. ``uv`` and stays differentiable
    through the evaluation point, so ``jacobian(psi, h(p))[1] @ jacobian(h, p)[1]``
    equals ``jacobian(lambda p: psi(h(p)), p)[1]`` including its gradients.

    The map must be pointwise (no batch norm, no attention across points) and
    side-effect free; ``"auto"`` may run it twice on its first call.
    """
    _check_uv(uv)
    if method == "forward":
        try:
            return _jacobian_forward(f, uv, create_graph)
        except (NotImplementedError, RuntimeError) as err:
            if _is_forward_ad_unsupported(err):
                raise NotImplementedError(
                    f"forward-mode AD is not available for an op used by the map ({err}); "
                    "use method='backward' or method='auto'"
                ) from err
            raise
    if method == "backward":
        return _jacobian_backward(f, uv, create_graph)
    if method == "finite_difference":
        return _jacobian_fd(f, uv, create_graph, step)
    if method == "auto":
        try:
            choice = _AUTO_CHOICE.get(f)
        except TypeError:  # not hashable
            choice = None
        if choice == "backward":
            return _jacobian_backward(f, uv, create_graph)
        try:
            out = _jacobian_forward(f, uv, create_graph)
            choice = "forward"
        except (NotImplementedError, RuntimeError) as err:
            if not _is_forward_ad_unsupported(err):
                raise
            log.debug("jacobian(method='auto'): forward mode unavailable (%s); using backward mode", err)
            out = _jacobian_backward(f, uv, create_graph)
            choice = "backward"
        try:
            _AUTO_CHOICE[f] = choice
        except TypeError:  # not weak-referenceable / hashable: no memo
            pass
        return out
    raise ValueError(f"unknown method {method!r}; expected one of {JACOBIAN_METHODS}")


def normals(J: Tensor, *, eps: float = 1e-12) -> Tensor:
    """Unit normals of a parametrised surface from its Jacobians.

    Shapes: ``J: (N, 3, 2)`` → ``(N, 3)``.

    ``n = (∂f/∂u × ∂f/∂v) / max(‖∂f/∂u × ∂f/∂v‖, eps)``: the orientation is the
    right-handed one induced by the (u, v) order (for the plane
    ``(u, v) ↦ (u, v, 0)`` it is +z). Where the map is degenerate (cross-product
    norm below ``eps``) the result is shorter than 1 (0 at a fully degenerate
    point) instead of NaN, and its gradient stays finite.
    """
    if J.dim() < 2 or J.shape[-2:] != (3, 2):
        raise ValueError(f"J must have shape (N, 3, 2), got {tuple(J.shape)}")
    c = torch.linalg.cross(J[..., 0], J[..., 1], dim=-1)
    norm = torch.sqrt(torch.clamp((c * c).sum(dim=-1, keepdim=True), min=eps * eps))
    return c / norm
