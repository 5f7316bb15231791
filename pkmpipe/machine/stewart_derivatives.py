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

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
import torch

from pkmpipe.machine.jets import Jet, friction_jet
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


def mtm(A: Tensor, B: Tensor) -> Tensor:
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


def _mtv(A: Tensor, v: Tensor) -> Tensor:
    """``Aᵀ v`` of ``(3, J, ...)`` blocks and ``(3, ...)`` vectors: ``(J, ...)``."""
    out = A[0] * v[0][None]
    for k in (1, 2):
        out.addcmul_(A[k], v[k][None])
    return out


def _stack_apply(Ms: Tensor, p: Tensor) -> Tensor:
    """``M_k p_j`` for stacked point-level ``Ms`` ``(K, 3, 3, P)`` and points ``p`` ``(3, L)``:
    ``(K, 3, L, P)``."""
    out = Ms[:, :, 0, None] * p[0][None, None, :, None]
    for k in (1, 2):
        out.addcmul_(Ms[:, :, k, None], p[k][None, None, :, None])
    return out


def _moment(g: Tensor, p: Tensor) -> Tensor:
    """``Σ_j g_j p_jᵀ`` ``(3, 3, P)`` of per-point vectors ``g`` ``(3, L, P)``."""
    return mtm(g.transpose(0, 1), p.T[..., None])


# --- the rotation and its derivatives -----------------------------------------------------------

_GENERATORS = (
    ((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
    ((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (-1.0, 0.0, 0.0)),
    ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
)


def _bmm3(A: Tensor, B: Tensor) -> Tensor:
    """``A_k B_k`` of stacked ``(K, 3, 3, ...)`` blocks."""
    out = A[:, :, 0, None] * B[:, 0][:, None]
    for k in (1, 2):
        out.addcmul_(A[:, :, k, None], B[:, k][:, None])
    return out


#: Derivative multi-indices ``(a, b, c)`` (orders in phi, theta, psi) up to fourth order.
_ORDERS = [(a, b, c) for a in range(5) for b in range(5) for c in range(5) if a + b + c <= 4]
_SLOT: dict[tuple[int, ...], int] = {o: i for i, o in enumerate(_ORDERS)}
_ZY = sorted({(c, b) for _, b, c in _ORDERS})


def _slots(order: int) -> Tensor:
    """Index ``(3,) * order`` into :data:`_ORDERS` of ``∂_{j1} … ∂_{j_order} R``."""
    grid = np.zeros((3,) * order, dtype=np.int64)
    for idx in np.ndindex(*grid.shape):
        grid[idx] = _SLOT[tuple(idx.count(k) for k in range(3))]
    return torch.as_tensor(grid)


_SLOTS = [_slots(k) for k in range(5)]
#: Gathers of the products ``(Rz^(c) Ry^(b)) Rx^(a)`` over :data:`_ORDERS`.
_GATHER = [
    torch.tensor([c for c, _ in _ZY]),
    torch.tensor([b for _, b in _ZY]),
    torch.tensor([_ZY.index((c, b)) for _, b, c in _ORDERS]),
    torch.tensor([a for a, _, _ in _ORDERS]),
]


class _RotationDerivatives:
    """All derivatives ``∂^k R / ∂eta_j …`` (``k <= 4``) of ``R = Rz(psi) Ry(theta) Rx(phi)``,
    ``eta = (phi, theta, psi)``, stacked ``(35, 3, 3, P)`` in :data:`_ORDERS`: each factor's
    ``k``-th derivative is its generator's ``k``-th power times the factor."""

    def __init__(self, eta: Tensor) -> None:
        c, s = torch.cos(eta), torch.sin(eta)  # (3, P)
        o, z = torch.ones_like(c[0]), torch.zeros_like(c[0])
        f = [
            ((o, z, z), (z, c[0], -s[0]), (z, s[0], c[0])),
            ((c[1], z, s[1]), (z, o, z), (-s[1], z, c[1])),
            ((c[2], -s[2], z), (s[2], c[2], z), (z, z, o)),
        ]
        axis = []
        for k in range(3):
            F = torch.stack([torch.stack(list(row)) for row in f[k]])
            G = torch.tensor(_GENERATORS[k], dtype=eta.dtype)[..., None]
            powers = [F]
            for _ in range(4):
                powers.append(_mm(G, powers[-1]))
            axis.append(torch.stack(powers))  # (5, 3, 3, P)
        zy = _bmm3(axis[2][_GATHER[0]], axis[1][_GATHER[1]])
        self.all = _bmm3(zy[_GATHER[2]], axis[0][_GATHER[3]])

    def full(self, order: int) -> Tensor:
        """``∂_{j1} … ∂_{j_order} R`` as ``(3,) * order + (3, 3, P)``."""
        return self.all[_SLOTS[order]]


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
        Ms = torch.cat(
            [D.all[:1], kin["D1"], kin["Vm"], kin["Ym"], kin["Rd"][None], kin["Rdd"][None]]
        )
        out = _stack_apply(Ms, p)  # (12, 3, L, P)
        self.r = out[0]
        self.u = x[:, None] + self.r - base[:, :, None]
        self.U = out[1:4].transpose(0, 1)  # (3, 3, L, P): column j the derivative in eta_j
        self.V = out[4:7].transpose(0, 1)
        self.Y = out[7:10].transpose(0, 1)
        self.ud = kin["xd"][:, None] + out[10]
        self.ua = kin["ax"][:, None] + out[11]

    def virtual(self, lam: Tensor, Lm: Tensor) -> None:
        """``δu = lambda_x + U lambda_eta`` and ``L = ∂δu/∂eta`` for the adjoint ``lambda``."""
        self.du = (
            lam[0:3, None] + self.U[:, 0] * lam[3] + self.U[:, 1] * lam[4] + self.U[:, 2] * lam[5]
        )
        self.L = _stack_apply(Lm, self.p).transpose(0, 1)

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
    """Point-level matrices ``(3, 3, P)`` and their stacks ``(3, 3, 3, P)`` (derivative index
    first): ``∂_j R``, ``Ṙ``, ``R̈``, ``V_j = Σ_l etȧ_l ∂_jl R`` and
    ``Y_j = Σ_l a_l ∂_jl R + Σ_lm etȧ_l etȧ_m ∂_jlm R``."""
    ed, ae = Xd[3:6], A[3:6]
    D1, D2, D3 = D.full(1), D.full(2), D.full(3)
    e1 = ed[:, None, None]
    ee = (ed[:, None] * ed[None])[:, :, None, None]
    return {
        "xd": Xd[0:3],
        "ax": A[0:3],
        "D1": D1,
        "D2": D2,
        "Rd": (D1 * e1).sum(0),
        "Rdd": (D1 * ae[:, None, None]).sum(0) + (D2 * ee).sum((0, 1)),
        "Vm": (D2 * e1[None]).sum(1),
        "Ym": (D2 * ae[None, :, None, None]).sum(1) + (D3 * ee[None]).sum((1, 2)),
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
    ``δu·f(u, u̇, ü) - mu n·δu + nu n·u̇`` (``f`` its Lagrangian force on the platform joint):
    ``Σ_t kappa_t(l) monomial_t`` in the atoms ``l = |u|``, ``a = u·ü``, ``b = u·δu``,
    ``c = ü·δu``, ``d = u·u̇``, ``e = u̇·δu``, ``q = |u̇|²``, ``gu = g·u``, ``gd = g·δu``."""
    u, ud, ua, du = legs.u, legs.ud, legs.ua, legs.du
    l = torch.sqrt(_dot(u, u))
    n = u / l
    at = {
        "a": _dot(u, ua),
        "b": _dot(u, du),
        "c": _dot(ua, du),
        "d": _dot(u, ud),
        "e": _dot(ud, du),
        "q": _dot(ud, ud),
        "gu": _dot(gvec, u),
        "gd": _dot(gvec, du),
    }
    k = _kappas(m, Jet(l, torch.ones_like(l), torch.zeros_like(l)), mu, nu)
    b, d = at["b"], at["d"]
    mono = [at["c"], at["a"] * b, d * at["e"], d * d * b, at["q"] * b, at["gd"], at["gu"] * b, b, d]
    dl = sum(kt.d1 * mt for kt, mt in zip(k, mono, strict=True))
    dll = sum(kt.d2 * mt for kt, mt in zip(k, mono, strict=True))
    first = _partials([kt.d0 for kt in k], at)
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
    # second derivatives in the atoms (the n nᵀ part of ∇²l = (1 - n nᵀ)/l joins psi_ll)
    k2, k3, k4, k5, k7 = (k[i].d0 for i in (1, 2, 3, 4, 6))
    pairs = [("l", "l", dll - dl / l), ("d", "d", 2.0 * k4 * b)]
    pairs += [("l", name, cf) for name, cf in _partials([kt.d1 for kt in k], at).items()]
    pairs += [("a", "b", k2), ("b", "q", k5), ("b", "d", 2.0 * k4 * d), ("d", "e", k3)]
    pairs += [("b", "gu", k7)]
    H = _atom_hessian(grads, pairs)
    # the atoms' own Hessians: ∇²l's (1 - n nᵀ)/l part, the dot products' identities
    for (w1, w2), diag in (
        ((WU, WU), dl / l),
        ((WU, WA), first["a"]),
        ((WU, WD), first["b"]),
        ((WA, WD), first["c"]),
        ((WU, WV), first["d"]),
        ((WV, WD), first["e"]),
        ((WV, WV), 2.0 * first["q"]),
    ):
        H[(w1, w2)].diagonal(0, 0, 1).add_(diag[..., None])
    return G, H


def _partials(k: list[Tensor], at: dict[str, Tensor]) -> dict[str, Tensor]:
    """``∂/∂atom`` of ``Σ_t k_t monomial_t`` (``k`` the coefficients or their ``l``-derivatives)."""
    a, b, d, e, q, gu = at["a"], at["b"], at["d"], at["e"], at["q"], at["gu"]
    return {
        "a": k[1] * b,
        "b": k[1] * a + k[4] * q + k[3] * d * d + k[6] * gu + k[7],
        "c": k[0],
        "d": k[2] * e + 2.0 * k[3] * d * b + k[8],
        "e": k[2] * d,
        "q": k[4] * b,
        "gu": k[6] * b,
        "gd": k[5],
    }


def _atom_hessian(grads: dict[str, _Grad], pairs: list[tuple[str, str, Tensor]]) -> _Hess:
    """``Σ_ab psi_ab ∇a ∇bᵀ`` by upper blocks, as ``Σ_a ∇a v_aᵀ`` with ``v_a = Σ_b psi_ab ∇b``;
    ``pairs`` lists each unordered pair once with its ``psi_ab``."""
    psi: dict[str, list[tuple[str, Tensor]]] = {name: [] for name in grads}
    for na, nb, coef in pairs:
        psi[na].append((nb, coef))
        if nb != na:
            psi[nb].append((na, coef))
    H: _Hess = {}
    for na, terms in psi.items():
        v: _Grad = {}
        for nb, coef in terms:
            for blk, vec in grads[nb].items():
                v[blk] = coef * vec if blk not in v else v[blk].addcmul_(coef, vec)
        for k1, va in grads[na].items():
            for k2, vb in v.items():
                if k1 <= k2:
                    _add(H, k1, k2, _outer(va, vb))
    return H


def _kappas(m: Stewart, L: Jet, mu: Tensor, nu: Tensor) -> list[Jet]:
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
            term = hw.sum(2) if Wb is None else mtm(Wb, hw).sum(2)
            acc = term if acc is None else acc + term
        if acc is not None:
            out[(c1, c2)] = acc
    return out


_ZZ = [(i, j) for i in range(6) for j in range(i, 6)]
_LZ = [(i, j) for i in (ZLX, ZLE) for j in range(6)]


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
    u, ud, U = legs.u, legs.ud, legs.U
    l = torch.sqrt(_dot(u, u))
    n = u / l
    J = torch.cat([n, _mtv(U, n)]).transpose(0, 1)  # (legs, 6, P)
    Ji = torch.linalg.inv(J.permute(2, 0, 1)).permute(1, 2, 0)  # (6, legs, P)
    mu = mtm(Ji, _task_force(m, legs, plat, mass, gvec)[:, None])[:, 0]  # J^{-T} F
    ld = _dot(n, ud)
    f0, f1, f2 = friction_jet(ld, m.F_v, m.F_c, m.eps_f)
    c = weights(mu + f0)
    lam = mtm(Ji.transpose(0, 1), c[:, None])[:, 0]  # J^{-1} c
    Lzz, Llz = _virtual_power(m, D, kin, Xd, A, lam, legs, plat, mass, gvec, mu, c * f1)
    # T = ∂mu/∂z = J^{-T} L_lambda z; Q = ∂(J lambda)/∂z; ∇l̇
    TF = mtm(Ji, Llz)
    du, L = legs.du, legs.L
    Qx = (du - (_dot(n, du) * n)) / l
    Q = torch.cat([Qx, _mtv(U, Qx) + _mtv(L, n)]).transpose(0, 1)
    nd = (ud - ld * n) / l
    Gl = torch.cat([nd, _mtv(U, nd) + _mtv(legs.V, n), n, _mtv(U, n)]).transpose(
        0, 1
    )  # (legs, 12, P): columns x, eta, ẋ, etȧ
    T = TF.clone()
    T[:, :12] += f1[:, None] * Gl
    QT = mtm(Q, TF)  # (6, 18, P)
    H = Lzz
    H[:6] -= QT
    H[:, :6] -= QT.transpose(0, 1)
    H[:12, :12] += mtm((c * f2)[:, None] * Gl, Gl)
    return InverseDynamicsDerivatives(mu + f0, T, H)


def _task_force(m: Stewart, legs: _Points, plat: _Points, mass: Tensor, gvec: Tensor) -> Tensor:
    """``F = Σ_points (∂u/∂X)ᵀ f`` ``(6, P)``: the legs' Lagrangian forces on the platform
    joints and the platform's point masses' ``m (ü - g)``."""
    u, ud, ua = legs.u, legs.ud, legs.ua
    l = torch.sqrt(_dot(u, u))
    k = _kappas(m, Jet(l, 0.0 * l, 0.0 * l), 0.0 * l, 0.0 * l)
    d = _dot(u, ud)
    radial = k[1].d0 * _dot(u, ua) + k[4].d0 * _dot(ud, ud) + k[3].d0 * d * d
    radial = radial + k[6].d0 * _dot(gvec, u)
    f = radial * u + k[0].d0 * ua + (k[2].d0 * d) * ud + k[5].d0 * gvec
    fp = mass * (plat.ua - gvec)
    return torch.cat([f.sum(1) + fp.sum(1), _mtv(legs.U, f).sum(1) + _mtv(plat.U, fp).sum(1)])


def _virtual_power(
    m: Stewart,
    D: _RotationDerivatives,
    kin: dict[str, Any],
    Xd: Tensor,
    A: Tensor,
    lam: Tensor,
    legs: _Points,
    plat: _Points,
    mass: Tensor,
    gvec: Tensor,
    mu: Tensor,
    nu: Tensor,
) -> tuple[Tensor, Tensor]:
    """``L_zz`` ``(18, 18, P)`` and ``L_lambda z`` ``(6, 18, P)`` of the virtual power
    ``L = lambdaᵀ F - muᵀ J lambda + nuᵀ l̇`` (``lambda, mu, nu`` held fixed)."""
    Lm = (kin["D2"] * lam[None, 3:6, None, None]).sum(1)
    legs.virtual(lam, Lm)
    plat.virtual(lam, Lm)
    G1, H1 = _leg_scalar(m, legs, gvec, mu, nu)
    G2, H2 = _point_mass_scalar(mass, plat, gvec)
    targets = _ZZ + _LZ
    B = _chain(H1, legs.W(), targets)
    for key, blk in _chain(H2, plat.W(), targets).items():
        B[key] = blk if key not in B else B[key] + blk
    _second_order(B, D, Xd, A, lam, legs, plat, G1, G2)
    P = Xd.shape[1]
    Lzz = Xd.new_zeros(18, 18, P)
    Llz = Xd.new_zeros(6, 18, P)
    for (i, j), blk in B.items():
        if i < 6:
            Lzz[3 * i : 3 * i + 3, 3 * j : 3 * j + 3] = blk
            if i != j:
                Lzz[3 * j : 3 * j + 3, 3 * i : 3 * i + 3] = blk.transpose(0, 1)
        else:
            Llz[3 * (i - 6) : 3 * (i - 6) + 3, 3 * j : 3 * j + 3] = blk
    return Lzz, Llz


def _second_order(
    B: dict[tuple[int, int], Tensor],
    D: _RotationDerivatives,
    Xd: Tensor,
    A: Tensor,
    lam: Tensor,
    legs: _Points,
    plat: _Points,
    G1: _Grad,
    G2: _Grad,
) -> None:
    """Add ``Σ_points g_w · ∇²_{z'} w``: the curvature of ``u = x + R p - b``,
    ``u̇ = ẋ + Ṙ p``, ``ü = a_x + R̈ p``, ``δu = lambda_x + (Σ lambda_eta,j ∂_j R) p``, through
    ``<C_w, ∂^k R>`` with the moments ``C_w = Σ_points g_w pᵀ``."""
    C = []
    for blk in (WU, WV, WA, WD):
        parts = [_moment(G[blk], pts.p) for G, pts in ((G1, legs), (G2, plat)) if blk in G]
        C.append(sum(parts[1:], parts[0]))
    Cs = torch.stack(C)  # (4, 3, 3, P)
    inner = Cs[:, None, 0, 0] * D.all[None, :, 0, 0]  # (4, 35, P): <C_w, ∂^k R>
    for m, n in itertools.product(range(3), range(3)):
        if m or n:
            inner.addcmul_(Cs[:, None, m, n], D.all[None, :, m, n])
    I2, I3, I4 = (inner[:, _SLOTS[k]] for k in (2, 3, 4))
    ed, ae, le = Xd[3:6], A[3:6], lam[3:6]

    def along(T: Tensor, w: Tensor) -> Tensor:  # contract the last derivative index
        return (T * w).sum(-2)

    ed3 = along(I3[WA], ed)
    ee = I2[WU] + along(I3[WV], ed) + along(I3[WA], ae) + along(along(I4[WA], ed), ed)
    ee = ee + along(I3[WD], le)
    for key, v in (
        ((ZE, ZE), ee),
        ((ZE, ZED), I2[WV] + 2.0 * ed3),
        ((ZE, ZAE), I2[WA]),
        ((ZED, ZED), 2.0 * I2[WA]),
        ((ZLE, ZE), I2[WD]),
    ):
        B[key] = v if key not in B else B[key] + v
