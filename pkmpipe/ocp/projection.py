"""The final state as an affine map of the accelerations, and the exact correction onto the goal
(SPEC §5, §10).

With the exact step (``v`` held per period, no contact in the dynamics) the final state of a
move is, for fixed periods ``h``,

    Ẋ_N = Ẋ_0 + Σ_j h_j v_j,        X_N = X_0 + T Ẋ_0 + Σ_j c_j v_j,
    c_j = h_j (T - t_j) - h_j² / 2,  t_j = Σ_{i<j} h_i,  T = t_N,

affine in ``v``. So any ``(h, v)`` is moved onto ``X_N = X_T``, ``Ẋ_N = 0`` by the
minimum-norm (or weighted) correction ``dv = -W⁻¹ Aᵀ (A W⁻¹ Aᵀ)⁻¹ c`` of ``v``: ``2 n`` linear
equations per move (``n`` the task dimension). ALD projects every iterate this way; the online
planner projects its proposals the same way.

Every function runs on numpy arrays and torch tensors alike (the namespace of ``h``). Shapes:
``h`` ``(B, N)`` (s), ``v`` ``(B, N, n)`` (m/s²), ``X0``, ``Xd0``, ``goal`` ``(B, n)``; the
decision vector ``z = (h, v)`` flattens ``v`` per period, ``(v_0, v_1, …)`` with the ``n`` axes
of each period together.
"""

from __future__ import annotations

from typing import Any

from pkmpipe.machine._array import concat, cumsum1, namespace


def final_state_jacobian(h: Any, v: Any, X0: Any, Xd0: Any, goal: Any) -> tuple[Any, Any]:
    """Final-state residual ``c = (X_N - X_T, Ẋ_N)`` ``(B, 2n)`` and its Jacobian ``A``
    ``(B, 2n, N + N n)`` in ``z = (h, v)``, in closed form for the exact step."""
    xp = namespace(h)
    b, N = h.shape
    n = v.shape[-1]
    zero = xp.zeros((b, 1), dtype=h.dtype)
    t = concat(xp, [zero, cumsum1(xp, h)], 1)  # (b, N+1)
    T = t[:, -1:]
    Xd = Xd0[:, None] + concat(
        xp, [xp.zeros((b, 1, n), dtype=h.dtype), cumsum1(xp, h[..., None] * v)], 1
    )
    c_j = h * (T - t[:, :-1]) - 0.5 * h * h  # (b, N)
    XN = X0 + T * Xd0 + (c_j[..., None] * v).sum(1)
    c = concat(xp, [XN - goal, Xd[:, -1]], 1)
    A = xp.zeros((b, 2 * n, N + n * N), dtype=h.dtype)
    dXdh = Xd[:, :-1] + v * (T - t[:, :-1])[..., None]  # (b, N, n)
    for a in range(n):
        A[:, a, :N] = dXdh[..., a]
        A[:, n + a, :N] = v[..., a]
        A[:, a, N + a :: n] = c_j
        A[:, n + a, N + a :: n] = h
    return c, A


def minimum_norm_correction(c: Any, A: Any, winv: Any = None, reg: float = 1e-15) -> Any:
    """The correction ``dx`` ``(B, m)`` of least ``Σ w_i dx_i²`` with ``A dx = -c``.

    ``c`` ``(B, r)``, ``A`` ``(B, r, m)``; ``winv`` ``(B, m)`` holds ``1 / w_i`` (0 freezes a
    component; ``None``: the Euclidean norm). ``reg`` regularizes ``A W⁻¹ Aᵀ`` for rows whose
    free components cannot move the residual (such a row gets no correction).
    """
    xp = namespace(c)
    Aw = A if winv is None else A * winv[:, None, :]
    eye = xp.eye(A.shape[1], dtype=A.dtype)
    S = Aw @ _mT(xp, A) + reg * eye
    return -(_mT(xp, Aw) @ xp.linalg.solve(S, c[..., None]))[..., 0]


def project_to_goal(h: Any, v: Any, X0: Any, Xd0: Any, goal: Any, winv: Any = None) -> Any:
    """``v`` ``(B, N, n)`` moved onto ``X_N = goal``, ``Ẋ_N = 0`` by the minimum-norm (with
    ``winv`` ``(B, N, n)``: weighted, ``1 / w``) correction; exact in one step, since the
    final state is affine in ``v`` for fixed ``h``.

    The equations decouple per axis ``a``: ``Σ_j c_j dv_ja = -r_Xa``, ``Σ_j h_j dv_ja = -r_Ẋa``,
    so the correction is ``dv_ja = -w_ja⁻¹ (c_j λ_a + h_j μ_a)`` with ``(λ_a, μ_a)`` from one
    2×2 system per axis (the same correction :func:`minimum_norm_correction` computes from the
    full Jacobian, in a handful of array operations).
    """
    xp = namespace(h)
    t = cumsum1(xp, h)  # (b, N): t_{j+1}
    T = t[:, -1:]
    c = h * ((T - t) + 0.5 * h)  # (b, N): dX_N / dv_j per axis, h_j (T - t_j) - h_j² / 2
    if winv is None:
        # [[Σ c², Σ c h, Σ c v], [Σ c h, Σ h², Σ h v]] by one product, (b, 2, 2 + n)
        W = concat(xp, [c[..., None], h[..., None], v], 2)  # (b, N, 2 + n)
        G = _mT(xp, W[..., :2]) @ W
        cc, ch, hh = G[:, 0, 0:1], G[:, 0, 1:2], G[:, 1, 1:2]
        rX = X0 + T * Xd0 + G[:, 0, 2:] - goal  # (b, n): X_N - X_T
        rV = Xd0 + G[:, 1, 2:]  # Ẋ_N
    else:
        rX = X0 + T * Xd0 + (c[..., None] * v).sum(1) - goal
        rV = Xd0 + (h[..., None] * v).sum(1)
        cw, hw = c[..., None] * winv, h[..., None] * winv  # (b, N, n)
        cc, ch, hh = (
            (cw * c[..., None]).sum(1),
            (cw * h[..., None]).sum(1),
            (hw * h[..., None]).sum(1),
        )
    det = cc * hh - ch * ch
    lam = (hh * rX - ch * rV) / det
    mu = (cc * rV - ch * rX) / det
    dv = c[..., None] * lam[:, None] + h[..., None] * mu[:, None]  # minus the correction
    if winv is not None:
        return v + -dv * winv
    return v - dv


def _mT(xp: Any, A: Any) -> Any:
    """Swap the last two axes of a ``(B, r, m)`` array."""
    return A.transpose(0, 2, 1) if xp.__name__ == "numpy" else A.transpose(1, 2)
