"""Exact first and weighted second derivatives of the Gough–Stewart inverse dynamics, closed form.

At points ``z = (X, Ẋ, a)`` (18 variables: pose, Euler-angle rates, accelerations ``Ẍ = a``) and
for weights ``c`` (one per leg, held fixed), :func:`inverse_dynamics_derivatives` returns the leg
forces ``tau`` of :meth:`~pkmpipe.machine.stewart.Stewart.inverse_dynamics`, their Jacobian
``∂tau/∂z`` and the weighted Hessian ``Σ_i c_i ∇²tau_i``: what ALD's Newton loop needs of the
force rows and the energy cost (the outer function's gradient ``c``, :mod:`pkmpipe.ocp.stewart_derivatives`).

Method. ``tau = J^{-T} F + tau_f(J Ẋ)`` with ``F`` the task force. With ``mu = J^{-T} F`` and
``lambda = J^{-1} c`` held fixed, ``c·J^{-T}F`` has the Hessian ``L_zz - Qᵀ T - Tᵀ Q`` of the
virtual power ``L = lambdaᵀ F - muᵀ J lambda`` (``T = ∂mu/∂z``, ``Q = ∂(J lambda)/∂z``), and
``L`` is a sum over points of the bodies: per leg a scalar of the leg vector ``u`` and its
derivatives ``u̇, ü`` and of its virtual velocity ``δu = ∂u/∂X lambda``, from the leg's
Lagrangian (``T_leg = ½ k(l) |u̇|² + ½ (m_pis - k(l)) l̇²``, ``k = K/l²``); the platform is seven
point masses of its mass, first and second moments (the same Newton–Euler wrench exactly). Each
point scalar is a polynomial in nine dot products of those vectors with coefficients in ``l``;
its 12-variable Hessian is a few outer products of 3-vectors, chained to ``z`` through the
rigid-body kinematics ``u = x + R p - b``, ``u̇ = ẋ + Ṙ p``, ``ü = a_x + R̈ p`` with the
derivatives of ``R = Rz(psi) Ry(theta) Rx(phi)`` up to fourth order (each factor's are its
generator's powers). Friction adds ``Σ c_i tau_f''(l̇_i) ∇l̇_i ∇l̇_iᵀ`` and the Hessian of
``Σ c_i tau_f'(l̇_i) l̇_i``, which joins ``L``.

Layout: small axes lead, the points last (``(3, 3, L, P)`` for ``L`` bodies' points over ``P``
states), so every operation runs on contiguous blocks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
import torch

from pkmpipe.machine.stewart import Stewart

Tensor = torch.Tensor
#: Blocks of ``w`` per point: ``u``, ``u̇``, ``ü``, ``δu``.
WU, WV, WA, WD = range(4)
#: Blocks of ``z' = (x, eta, ẋ, etȧ, a_x, a_eta, lambda_x, lambda_eta)`` (3 each).
ZX, ZE, ZXD, ZED, ZAX, ZAE, ZLX, ZLE = range(8)


@dataclass(frozen=True)
class InverseDynamicsDerivatives:
    """Leg forces ``tau`` ``(6, P)`` (N), Jacobian ``T`` ``(6, 18, P)`` in
    ``z = (X, Ẋ, a)`` and weighted Hessian ``H = Σ_i c_i ∇²tau_i`` ``(18, 18, P)``."""

    tau: Tensor
    T: Tensor
    H: Tensor


# --- small linear algebra on leading axes -----------------------------------------------------


def _dot(a: Tensor, b: Tensor) -> Tensor:
    """``Σ_k a_k b_k`` over the leading axis (length 3, broadcast)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _outer(a: Tensor, b: Tensor) -> Tensor:
    return a[:, None] * b[None]


def _mtm(A: Tensor, B: Tensor) -> Tensor:
    """``Σ_k A[k, i] B[k, j]`` of ``(K, I, ...)`` and ``(K, J, ...)`` blocks: ``Aᵀ B``."""
    out = A[0][:, None] * B[0][None]
    for k in range(1, A.shape[0]):
        out.addcmul_(A[k][:, None], B[k][None])
    return out


def _mm(A: Tensor, B: Tensor) -> Tensor:
    """``A B`` of ``(3, 3, ...)`` blocks."""
    out = A[:, 0, None] * B[0]
    for k in (1, 2):
        out.addcmul_(A[:, k, None], B[k])
    return out


def _apply(M: Tensor, p: Tensor) -> Tensor:
    """``M p_j`` for point-level ``M`` ``(3, 3, P)`` and constant points ``p`` ``(3, L)``:
    ``(3, L, P)``."""
    out = M[:, 0, None] * p[0][None, :, None]
    for k in (1, 2):
        out.addcmul_(M[:, k, None], p[k][None, :, None])
    return out


def _mtv(A: Tensor, v: Tensor) -> Tensor:
    """``Aᵀ v`` of ``(3, J, ...)`` blocks and ``(3, ...)`` vectors: ``(J, ...)``."""
    out = A[0] * v[0][None]
    for k in (1, 2):
        out.addcmul_(A[k], v[k][None])
    return out


def _moment(g: Tensor, p: Tensor) -> Tensor:
    """``Σ_j g_j p_jᵀ`` ``(3, 3, P)`` of per-point vectors ``g`` ``(3, L, P)``."""
    return _mtm(g.transpose(0, 1), p.T[..., None])


def _inner(C: Tensor, M: Tensor) -> Tensor:
    return (C * M).sum((0, 1))


def _bmm_tn(A: Tensor, B: Tensor) -> Tensor:
    """``Σ_k A[k, i, p] B[k, j, p]`` ``(i, j, P)``."""
    return _mtm(A, B)


# --- the rotation and its derivatives -----------------------------------------------------------

_GENERATORS = (
    ((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
    ((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (-1.0, 0.0, 0.0)),
    ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
)


class _RotationDerivatives:
    """``∂^k R / ∂eta_j …`` of ``R = Rz(psi) Ry(theta) Rx(phi)``, ``eta = (phi, theta, psi)``, as
    ``(3, 3, P)`` blocks keyed by the sorted index tuple (memoized): each factor's ``k``-th
    derivative is ``G^k`` times the factor, ``G`` its generator."""

    def __init__(self, eta: Tensor) -> None:
        c, s = torch.cos(eta), torch.sin(eta)  # (3, P)
        o, z = torch.ones_like(c[0]), torch.zeros_like(c[0])
        f = [
            ((o, z, z), (z, c[0], -s[0]), (z, s[0], c[0])),
            ((c[1], z, s[1]), (z, o, z), (-s[1], z, c[1])),
            ((c[2], -s[2], z), (s[2], c[2], z), (z, z, o)),
        ]
        self._axis = []
        for k in range(3):
            F = torch.stack([torch.stack(list(row)) for row in f[k]])
            G = torch.tensor(_GENERATORS[k], dtype=eta.dtype)[..., None]
            powers = [F]
            for _ in range(4):
                powers.append(_mm(G, powers[-1]))
            self._axis.append(powers)
        self._memo: dict[tuple[int, ...], Tensor] = {}

    def __call__(self, *idx: int) -> Tensor:
        key = tuple(sorted(idx))
        out = self._memo.get(key)
        if out is None:
            cnt = [key.count(k) for k in range(3)]
            Rz, Ry, Rx = (self._axis[k][cnt[k]] for k in (2, 1, 0))
            out = _mm(_mm(Rz, Ry), Rx)
            self._memo[key] = out
        return out

    def along(self, w: Tensor, *idx: int) -> Tensor:
        """``Σ_l w_l ∂_l ∂_idx R`` for a point-level ``w`` ``(3, P)``."""
        return sum(w[l] * self(*idx, l) for l in range(3))  # type: ignore[return-value]

    def along2(self, w: Tensor, *idx: int) -> Tensor:
        """``Σ_lm w_l w_m ∂_l ∂_m ∂_idx R``."""
        out = 0.0 * self(*idx)
        for l in range(3):
            for m in range(l, 3):
                out = out + (w[l] * w[m] * (1.0 if l == m else 2.0)) * self(*idx, l, m)
        return out


# --- the bodies as points -----------------------------------------------------------------------


@cache
def _platform_points(m_p: float, I_p: tuple[Any, ...], com: tuple[float, ...]) -> tuple[Any, Any]:
    """Seven point masses (kg) and positions (m, platform frame, ``(3, 7)``) with the platform's
    mass, first moment and inertia about its centre of mass: ``±q_k`` about it with
    ``s_k / 2`` each (``S = ½ tr(I) 1 - I = Σ s_k q_k q_kᵀ``), the rest at the centre."""
    Ic = np.asarray(I_p, dtype=float)
    S = 0.5 * np.trace(Ic) * np.eye(3) - Ic
    s, Qm = np.linalg.eigh(S)
    c = np.asarray(com, dtype=float)
    pos = [c] + [c + sg * Qm[:, k] for k in range(3) for sg in (1.0, -1.0)]
    mass = [m_p - s.sum()] + [0.5 * s[k] for k in range(3) for _ in (1, -1)]
    return np.array(mass), np.stack(pos, 1)


class _Points:
    """Positions, velocities, accelerations and the chain matrices of body points ``p``
    ``(3, L)`` (platform frame) at the states: ``U = ∂u/∂eta``, ``V = ∂u̇/∂eta``,
    ``Y = ∂ü/∂eta`` (each ``(3, 3, L, P)``, column ``j`` the derivative in ``eta_j``)."""

    def __init__(
        self, D: _RotationDerivatives, kin: dict[str, Any], p: Tensor, x: Tensor, base: Tensor
    ) -> None:
        self.p = p
        self.r = _apply(D(), p)
        self.u = x[:, None] + self.r - base[:, :, None]
        self.U = torch.stack([_apply(D(j), p) for j in range(3)], 1)
        self.V = torch.stack([_apply(kin["Vm"][j], p) for j in range(3)], 1)
        self.Y = torch.stack([_apply(kin["Ym"][j], p) for j in range(3)], 1)
        self.ud = kin["xd"][:, None] + _apply(kin["Rd"], p)
        self.ua = kin["ax"][:, None] + _apply(kin["Rdd"], p)

    def virtual(self, lam: Tensor, Lm: list[Tensor]) -> None:
        """``δu = lambda_x + U lambda_eta`` and ``L = ∂δu/∂eta`` for the adjoint ``lambda``."""
        self.du = (
            lam[0:3, None] + self.U[:, 0] * lam[3] + self.U[:, 1] * lam[4] + self.U[:, 2] * lam[5]
        )
        self.L = torch.stack([_apply(Lm[j], self.p) for j in range(3)], 1)

    def W(self) -> dict[tuple[int, int], Tensor | None]:
        """``∂w/∂z'`` in 3×3 blocks (``None``: the identity)."""
        return {
            (WU, ZX): None,
            (WU, ZE): self.U,
            (WV, ZE): self.V,
            (WV, ZXD): None,
            (WV, ZED): self.U,
            (WA, ZE): self.Y,
            (WA, ZED): 2.0 * self.V,
            (WA, ZAX): None,
            (WA, ZAE): self.U,
            (WD, ZE): self.L,
            (WD, ZLX): None,
            (WD, ZLE): self.U,
        }


def _kinematics(D: _RotationDerivatives, Xd: Tensor, A: Tensor) -> dict[str, Any]:
    """Point-level matrices: ``Ṙ``, ``R̈`` and the columns ``V_j = Σ_l etȧ_l ∂_jl R``,
    ``Y_j = Σ_l a_l ∂_jl R + Σ_lm etȧ_l etȧ_m ∂_jlm R``."""
    ed, ae = Xd[3:6], A[3:6]
    return {
        "xd": Xd[0:3],
        "ax": A[0:3],
        "Rd": D.along(ed),
        "Rdd": D.along(ae) + D.along2(ed),
        "Vm": [D.along(ed, j) for j in range(3)],
        "Ym": [D.along(ae, j) + D.along2(ed, j) for j in range(3)],
    }


# --- the point scalars of the virtual power -----------------------------------------------------

_Grad = dict[int, Tensor]
_Hess = dict[tuple[int, int], Tensor]


def _add(H: _Hess, k: int, m: int, block: Tensor) -> None:
    """Add ``block`` to the ``(k, m)`` block of a symmetric Hessian stored by its upper blocks."""
    key, blk = ((k, m), block) if k <= m else ((m, k), block.transpose(0, 1))
    H[key] = blk if key not in H else H[key] + blk


def _eye_times(s: Tensor) -> Tensor:
    eye = torch.eye(3, dtype=s.dtype).reshape(3, 3, *([1] * s.dim()))
    return eye * s


def _leg_scalar(
    m: Stewart, legs: _Points, gvec: Tensor, mu: Tensor, nu: Tensor
) -> tuple[_Grad, _Hess]:
    """Gradient and Hessian in ``w = (u, u̇, ü, δu)`` of every leg's
    ``δu·f(u, u̇, ü) - mu n·δu + nu n·u̇`` (``f`` its Lagrangian force on the platform joint)."""
    from pkmpipe.ocp.period_derivatives import _Jet

    u, ud, ua, du = legs.u, legs.ud, legs.ua, legs.du
    l = torch.sqrt(_dot(u, u))
    n = u / l
    atoms = {
        "a": _dot(u, ua),
        "b": _dot(u, du),
        "c": _dot(ua, du),
        "d": _dot(u, ud),
        "e": _dot(ud, du),
        "q": _dot(ud, ud),
        "gu": _dot(gvec, u),
        "gd": _dot(gvec, du),
    }
    a, b, c, d, e, q, gu, gd = atoms.values()
    k = _kappas(m, _Jet(l, torch.ones_like(l), torch.zeros_like(l)), mu, nu)
    k1, k2, k3, k4, k5, k6, k7, k8, k9 = k
    d2 = d * d
    # the scalar is Σ_t kappa_t(l) monomial_t(a, …, gd)
    mono = [c, a * b, d * e, d2 * b, q * b, gd, gu * b, b, d]
    dl = sum(kt.d1 * mt for kt, mt in zip(k, mono, strict=True))
    dll = sum(kt.d2 * mt for kt, mt in zip(k, mono, strict=True))
    first = {
        "a": k2.d0 * b,
        "b": k2.d0 * a + k5.d0 * q + k4.d0 * d2 + k7.d0 * gu + k8.d0,
        "c": k1.d0,
        "d": k3.d0 * e + 2.0 * k4.d0 * d * b + k9.d0,
        "e": k3.d0 * d,
        "q": k5.d0 * b,
        "gu": k7.d0 * b,
        "gd": k6.d0,
    }
    cross_l = {
        "a": k2.d1 * b,
        "b": k2.d1 * a + k5.d1 * q + k4.d1 * d2 + k7.d1 * gu + k8.d1,
        "c": k1.d1,
        "d": k3.d1 * e + 2.0 * k4.d1 * d * b + k9.d1,
        "e": k3.d1 * d,
        "q": k5.d1 * b,
        "gu": k7.d1 * b,
        "gd": k6.d1,
    }
    second = [
        ("a", "b", k2.d0),
        ("b", "q", k5.d0),
        ("b", "d", 2.0 * k4.d0 * d),
        ("d", "e", k3.d0),
        ("b", "gu", k7.d0),
    ]
    grads: dict[str, _Grad] = {
        "l": {WU: n},
        "a": {WU: ua, WA: u},
        "b": {WU: du, WD: u},
        "c": {WA: du, WD: ua},
        "d": {WU: ud, WV: u},
        "e": {WV: du, WD: ud},
        "q": {WV: 2.0 * ud},
        "gu": {WU: gvec + 0.0 * u},
        "gd": {WD: gvec + 0.0 * u},
    }
    G: _Grad = {}
    for name, coef in [("l", dl), *first.items()]:
        for blk, vec in grads[name].items():
            G[blk] = coef * vec if blk not in G else G[blk] + coef * vec
    H: _Hess = {}
    # second derivatives of the outer scalar
    _sym(H, dll - dl / l, grads["l"], grads["l"])
    for name, coef in cross_l.items():
        _sym(H, coef, grads["l"], grads[name])
    for na, nb, coef in second:
        _sym(H, coef, grads[na], grads[nb])
    _sym(H, 2.0 * k4.d0 * b, grads["d"], grads["d"])
    # the atoms' own Hessians: ∇²l = (1 - n nᵀ)/l (its n nᵀ part is above), the dot products'
    for (k1, k2), diag in (
        ((WU, WU), dl / l),
        ((WU, WA), first["a"]),
        ((WU, WD), first["b"]),
        ((WA, WD), first["c"]),
        ((WU, WV), first["d"]),
        ((WV, WD), first["e"]),
        ((WV, WV), 2.0 * first["q"]),
    ):
        H[(k1, k2)].diagonal(0, 0, 1).add_(diag[..., None])
    return G, H


def _sym(H: _Hess, coef: Tensor, ga: _Grad, gb: _Grad) -> None:
    """``H += coef (∇a ∇bᵀ + ∇b ∇aᵀ) / (1 + [a is b])``: the Hessian term of a second derivative
    ``coef`` of the outer scalar in atoms ``a``, ``b``, by upper blocks."""
    scale = 0.5 if ga is gb else 1.0
    for x, y in ((ga, gb), (gb, ga)):
        for k, vx in x.items():
            for m, vy in y.items():
                if k <= m:
                    _add(H, k, m, (scale * coef) * _outer(vx, vy))


def _kappas(m: Stewart, L: Any, mu: Tensor, nu: Tensor) -> list[Any]:
    """Jets in ``l`` of the coefficients of the leg scalar's monomials
    ``(c, ab, de, d²b, qb, gδ, gu b, b, d)``."""
    k0, s0, m2 = m._leg_constants()
    e2 = m.e_pis
    sig = s0 - m2 * e2
    iL = L.reciprocal()
    iL2 = iL * iL
    iL3 = iL2 * iL
    lc = L + (-e2)
    K = lc * lc * m2 + k0
    k = K * iL2
    kp = lc * iL2 * (2.0 * m2) - K * iL3 * 2.0
    beta = k * -1.0 + m2
    return [
        k,
        beta * iL2,
        kp * iL,
        (beta * iL2 + kp * iL * 0.5) * iL2 * -1.0,
        beta * iL2 - kp * iL * 0.5,
        iL * (-sig) + (-m2),
        iL3 * sig,
        iL * (-mu),
        iL * nu,
    ]


def _point_mass_scalar(mass: Tensor, pts: _Points, gvec: Tensor) -> tuple[_Grad, _Hess]:
    """Gradient and Hessian in ``w`` of ``m (ü - g)·δu`` per point mass ``m`` ``(L, 1)``."""
    G = {WA: mass * pts.du, WD: mass * (pts.ua - gvec)}
    H = {(WA, WD): _eye_times(mass + 0.0 * pts.du[0])}
    return G, H


def _chain(
    H: _Hess, W: dict[tuple[int, int], Tensor | None], targets: list[tuple[int, int]]
) -> dict[tuple[int, int], Tensor]:
    """Blocks ``(c1, c2)`` of ``Σ_points Wᵀ H W`` (points summed), ``(3, 3, P)`` each."""

    def get(k: int, m: int) -> Tensor | None:
        if k <= m:
            return H.get((k, m))
        blk = H.get((m, k))
        return None if blk is None else blk.transpose(0, 1)

    needed = {c2 for _, c2 in targets}
    HW: dict[tuple[int, int], Tensor] = {}
    for k1 in range(4):
        for (k2, c2), Wb in W.items():
            h = get(k1, k2) if c2 in needed else None
            if h is None:
                continue
            term = h if Wb is None else _mm(h, Wb)
            HW[(k1, c2)] = term if (k1, c2) not in HW else HW[(k1, c2)] + term
    out: dict[tuple[int, int], Tensor] = {}
    for c1, c2 in targets:
        acc = None
        for (k1, cw), Wb in W.items():
            if cw != c1 or (k1, c2) not in HW:
                continue
            hw = HW[(k1, c2)]
            term = hw.sum(2) if Wb is None else _mtm(Wb, hw).sum(2)
            acc = term if acc is None else acc + term
        if acc is not None:
            out[(c1, c2)] = acc
    return out


def _merge(a: _Grad, b: _Grad) -> None:
    for k, v in b.items():
        a[k] = v if k not in a else a[k] + v


_ZZ = [(i, j) for i in range(6) for j in range(i, 6)]
_LZ = [(i, j) for i in (ZLX, ZLE) for j in range(6)]


def _friction(m: Stewart, s: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``tau_f(s)`` and its first two derivatives in the joint speed ``s``."""
    from pkmpipe.ocp.period_derivatives import _smooth

    return _smooth(s, m.F_v, m.F_c, m.eps_f)


def inverse_dynamics_derivatives(
    m: Stewart, X: Tensor, Xd: Tensor, A: Tensor, weights: Callable[[Tensor], Tensor]
) -> InverseDynamicsDerivatives:
    """``tau``, ``∂tau/∂z`` and ``Σ_i c_i ∇²tau_i`` at ``z = (X, Ẋ, a)``.

    ``X, Xd, A`` ``(6, P)``: poses (m, rad), their rates and accelerations; ``weights`` maps the
    forces ``tau`` ``(6, P)`` to the weights ``c`` ``(6, P)`` (an outer function's gradient,
    which depends on them). float64 tensors, no autograd.
    Task contact (``C_v``, ``C_d`` non-zero) is not covered: :class:`NotImplementedError`.
    """
    if m.has_contact:
        raise NotImplementedError(
            f"closed-form Stewart derivatives leave out the task contact force; machine.C_v = "
            f"{m.C_v}, machine.C_d = {m.C_d}"
        )
    dt = X.dtype
    gvec = torch.tensor((0.0, 0.0, -m.g), dtype=dt)[:, None, None]
    base = torch.as_tensor(m.base_points.T, dtype=dt)
    mass_np, rho_np = _platform_points(m.m_p, m.I_p, m.com)
    mass = torch.as_tensor(mass_np, dtype=dt)[:, None]
    D = _RotationDerivatives(X[3:6])
    kin = _kinematics(D, Xd, A)
    legs = _Points(D, kin, torch.as_tensor(m.platform_points.T, dtype=dt), X[0:3], base)
    rho = torch.as_tensor(rho_np, dtype=dt)
    plat = _Points(D, kin, rho, X[0:3], torch.zeros_like(rho))
    u, ud, ua, U = legs.u, legs.ud, legs.ua, legs.U
    # values: the legs' forces on the platform joints, the task force, J, mu and lambda
    from pkmpipe.ocp.period_derivatives import _Jet

    l = torch.sqrt(_dot(u, u))
    n = u / l
    k = _kappas(m, _Jet(l, 0.0 * l, 0.0 * l), 0.0 * l, 0.0 * l)
    a_, d_, q_, gu_ = _dot(u, ua), _dot(u, ud), _dot(ud, ud), _dot(gvec, u)
    radial = k[1].d0 * a_ + k[4].d0 * q_ + k[3].d0 * d_ * d_ + k[6].d0 * gu_
    f = radial * u + k[0].d0 * ua + (k[2].d0 * d_) * ud + k[5].d0 * gvec
    fp = mass * (plat.ua - gvec)
    F = torch.cat(
        [
            f.sum(1) + fp.sum(1),
            _mtv(U, f).sum(1) + _mtv(plat.U, fp).sum(1),
        ]
    )
    J = torch.cat([n, _mtv(U, n)]).transpose(0, 1)  # (legs, 6, P)
    Ji = torch.linalg.inv(J.permute(2, 0, 1)).permute(1, 2, 0)  # (6, legs, P)
    mu = _mtm(Ji, F[:, None])[:, 0]  # J^{-T} F
    ld = _dot(n, ud)
    f0, f1, f2 = _friction(m, ld)
    c = weights(mu + f0)
    lam = _mtm(Ji.transpose(0, 1), c[:, None])[:, 0]  # J^{-1} c
    nu = c * f1
    # the virtual power's Hessian in z' = (z, lambda)
    Lm = [D.along(lam[3:6], j) for j in range(3)]
    legs.virtual(lam, Lm)
    plat.virtual(lam, Lm)
    G1, H1 = _leg_scalar(m, legs, gvec, mu, nu)
    G2, H2 = _point_mass_scalar(mass, plat, gvec)
    targets = _ZZ + _LZ
    B = _chain(H1, legs.W(), targets)
    for key, blk in _chain(H2, plat.W(), targets).items():
        B[key] = blk if key not in B else B[key] + blk
    _second_order(B, D, kin, Xd, A, lam, legs, plat, G1, G2)
    P = X.shape[1]
    Lzz = X.new_zeros(18, 18, P)
    for (i, j), blk in B.items():
        if i < 6:
            Lzz[3 * i : 3 * i + 3, 3 * j : 3 * j + 3] = blk
            if i != j:
                Lzz[3 * j : 3 * j + 3, 3 * i : 3 * i + 3] = blk.transpose(0, 1)
    Llz = X.new_zeros(6, 18, P)
    for (i, j), blk in B.items():
        if i >= 6:
            Llz[3 * (i - 6) : 3 * (i - 6) + 3, 3 * j : 3 * j + 3] = blk
    # T = ∂mu/∂z = J^{-T} L_lambda z; Q = ∂(J lambda)/∂z; ∇l̇
    TF = _bmm_tn(Ji, Llz)
    du, L = legs.du, legs.L
    Qx = (du - (_dot(n, du) * n)) / l
    Q = torch.cat([Qx, _mtv(U, Qx) + _mtv(L, n)]).transpose(0, 1)
    nd = (ud - ld * n) / l
    Gl = torch.cat([nd, _mtv(U, nd) + _mtv(legs.V, n), n, _mtv(U, n)]).transpose(
        0, 1
    )  # (legs, 12, P): columns x, eta, ẋ, etȧ
    T = TF.clone()
    T[:, :12] += f1[:, None] * Gl
    QT = _bmm_tn(Q, TF)  # (6, 18, P)
    H = Lzz
    H[:6] -= QT
    H[:, :6] -= QT.transpose(0, 1)
    H[:12, :12] += _bmm_tn((c * f2)[:, None] * Gl, Gl)
    return InverseDynamicsDerivatives(mu + f0, T, H)


def _second_order(
    B: dict[tuple[int, int], Tensor],
    D: _RotationDerivatives,
    kin: dict[str, Tensor],
    Xd: Tensor,
    A: Tensor,
    lam: Tensor,
    legs: _Points,
    plat: _Points,
    G1: _Grad,
    G2: _Grad,
) -> None:
    """Add ``Σ_points g_w · ∇²_{z'} w``: the curvature of ``u = x + R p - b``,
    ``u̇ = ẋ + Ṙ p``, ``ü = a_x + R̈ p``, ``δu = lambda_x + (Σ lambda_eta,j ∂_j R) p``."""
    C = {}
    for blk in (WU, WV, WA, WD):
        parts = [_moment(G[blk], pts.p) for G, pts in ((G1, legs), (G2, plat)) if blk in G]
        C[blk] = sum(parts[1:], parts[0])
    ed, ae, le = Xd[3:6], A[3:6], lam[3:6]
    for j in range(3):
        for k in range(3):
            D2 = D(j, k)
            D3v = D.along(ed, j, k)
            ee = _inner(C[WU], D2) + _inner(C[WV], D3v)
            ee = ee + _inner(C[WA], D.along(ae, j, k) + D.along2(ed, j, k))
            ee = ee + _inner(C[WD], D.along(le, j, k))
            _add_entry(B, ZE, ZE, j, k, ee)
            _add_entry(B, ZE, ZED, j, k, _inner(C[WV], D2) + 2.0 * _inner(C[WA], D3v))
            _add_entry(B, ZE, ZAE, j, k, _inner(C[WA], D2))
            _add_entry(B, ZED, ZED, j, k, 2.0 * _inner(C[WA], D2))
            _add_entry(B, ZLE, ZE, j, k, _inner(C[WD], D2))


def _add_entry(
    B: dict[tuple[int, int], Tensor], c1: int, c2: int, j: int, k: int, v: Tensor
) -> None:
    """``B[c1, c2][j, k] += v`` for the full (not symmetrized) block ``(c1, c2)``."""
    if (c1, c2) not in B:
        B[(c1, c2)] = v.new_zeros(3, 3, *v.shape)
    B[(c1, c2)][j, k] = B[(c1, c2)][j, k] + v
