"""Spectral contact of a rigid periodic surface on a (visco)elastic half-space, load control.

In the frame of the rigid surface the rubber slides at ``velocity_m_s`` towards +x; in steady
state a material point sees a mode e^{iq·x} at ω = q_x v, so the surface displacement (into the
rubber) is

    ũ(q) = 2 p̃(q) / (|q| E*(q_x v)),       E*(ω) = 2 G*(ω)/(1 − ν),

with the mean (q = 0) left to the rigid approach.  E*(−ω) = conj E*(ω) keeps the kernel real;
on the Nyquist line the real part is used.  Contact: where p > 0 the rubber follows the surface,
u = h − h_max + δ; elsewhere the gap u − h + h_max − δ ≥ 0 and p = 0; the mean pressure is the
load.

Two solvers:

- Polonsky–Keer conjugate gradients (1999), for a real modulus only — CG on the contact set
  with the mean gap removed, conjugacy reset when the set changes, p < 0 clipped, penetrating
  points re-admitted, rescaling to the load; stop when Σ|p − p_old| / Σp < tol;
- an active set, for any modulus (the moving-frame viscoelastic operator is not symmetric, and
  Polonsky–Keer stalls on it): on each trial contact set C the bordered system
  [K_CC −1; 1ᵀ 0][p_C; c] = [h_C; load] is solved — by GMRES with FFT mat-vecs (on a zero-padded
  sub-window twice the set's extent, exact: :class:`SetKernel`), preconditioned by the
  whole-window inverse |q|E*/2 (exact in full contact; where that crawls, corrected by the
  exterior band next to the set, :class:`SetInverse`), loose while the set still moves and at the
  full tolerance once it has settled, or by a dense LU where that costs less than the GMRES
  iterations of the last solve (sets of ≤ ``options.dense_max`` points).  Points with p < 0
  leave C first;
  penetrating points join once none leaves, until C no longer changes. Converged means both the
  set and the linear solves converged; otherwise the result says so.  It starts from the elastic
  contact with Re E*, or — where the loss modulus matters at the contact's scales and that set is
  far too large — from the same problem solved on the grid half as fine; where the loss only
  displaces it (a measure between ``options.loss_shift`` and ``options.loss_dominance``), the
  Newton iteration
  below finds the set at once, from the coarsest grid up (the Newton ladder).  When the count of
  points with tension or penetration stops falling (a cycle: measured for an SLS with E∞/E0 = 1000
  at vτ/a ≈ 3e-4 … 2e-3) a Fischer–Burmeister semismooth Newton iteration finds the contact set
  and the active set finishes from it; where the half grid's set already cycled, the Newton
  iteration runs at once.  Its linear systems go to a flexible right-preconditioned GMRES
  (:func:`_gmres`, solved to the forcing on the true residual), their band's LU in single
  precision.

:func:`solve_contact` uses the active set (faster, also on elastic problems) with Polonsky–Keer
as the elastic fallback and for 1-D elastic profiles.

Float64 (but for that preconditioner's LU), rfft with ``scipy.fft`` workers; the memory is a
few N² arrays plus at most ~200 MB of Krylov vectors and the band's LUs (pieces of ≤
``options.band_max`` points, 18 MB each).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy import fft as sfft
from scipy.linalg import solve_triangular
from scipy.sparse.linalg import LinearOperator, gmres

from pipeline.contact.options import DEFAULT_OPTIONS, SolverOptions
from pipeline.contact.surfaces import Surface
from pipeline.materials import Prony

WORKERS = min(2, os.cpu_count() or 1)
THREADED_MIN = 512 * 512  # grid points from which the FFTs use WORKERS threads


def fft_workers(shape: tuple[int, ...]) -> int:
    """FFT threads for a grid: below 512² a second thread costs more than it saves (measured
    on the 2-core reference machine: an FFT pair at 256² 0.9 ms with one, 1.3–1.9 ms with
    two; equal at 512², two ahead from 1024²)."""
    return WORKERS if math.prod(shape) >= THREADED_MIN else 1


@dataclass(frozen=True)
class ContactSolution:
    """A converged (or flagged) contact state; SI.

    Attributes
    ----------
    pressure_Pa, gap_m, displacement_m
        On the surface's grid; the displacement is into the rubber, up to the approach.
    contact
        p > 0.
    mean_pressure_Pa, contact_fraction
        The load per nominal area and the fraction of the window in contact.
    approach_m
        δ: the rigid surface's highest point sits δ deep in the undeformed rubber.
    converged, iterations, outer_iterations, residual
        Convergence record: total Krylov/CG iterations, active-set updates (0 for
        Polonsky–Keer), and the last relative pressure change or Krylov residual.
    solver
        ``polonsky-keer`` or ``active-set gmres``.
    wall_time_s
        Time of the solve, s.
    """

    pressure_Pa: NDArray
    gap_m: NDArray
    displacement_m: NDArray
    contact: NDArray[np.bool_]
    mean_pressure_Pa: float
    contact_fraction: float
    approach_m: float
    converged: bool
    iterations: int
    outer_iterations: int
    residual: float
    solver: str
    wall_time_s: float
    warnings: list = field(default_factory=list)


def _moving_modulus(n: int, d: float, ndim: int, material: Prony,
                    velocity_m_s: float) -> tuple[NDArray, NDArray, NDArray]:
    """|q|, q_x and E*(q_x v) on the rfft grid of a periodic window of n (or n × n) cells of
    size d, m."""
    qx = 2 * np.pi * sfft.rfftfreq(n, d)
    if ndim == 1:
        QX, Q = qx, np.abs(qx)
    else:
        QX, QY = np.meshgrid(qx, 2 * np.pi * sfft.fftfreq(n, d))
        Q = np.hypot(QX, QY)
    E = material.contact_modulus(QX * velocity_m_s)
    if n % 2 == 0:  # Nyquist column: its mode is real, so is its modulus
        E[..., -1] = E[..., -1].real
    return Q, QX, E


def _to_sub(flat: NDArray, shape: tuple[int, ...], origin: list[int],
            sub_shape: tuple[int, ...]) -> NDArray:
    """Flat indices on a periodic sub-window starting at ``origin`` of flat window indices."""
    ny, nx = shape
    iy, ix = np.divmod(flat, nx)
    return (iy - origin[0]) % ny * sub_shape[1] + (ix - origin[1]) % nx


class Kernel:
    """u = K p on a periodic grid: the moving-frame compliance 2/(|q| E*(q_x v))."""

    def __init__(self, surface: Surface, material: Prony, velocity_m_s: float) -> None:
        d, n = surface.dx_m, surface.x_m.size
        self.shape = surface.height_m.shape
        self.workers = fft_workers(self.shape)
        Q, QX, E = _moving_modulus(n, d, surface.ndim, material, velocity_m_s)
        self.modulus = E
        self.material, self.velocity_m_s, self.dx_m = material, velocity_m_s, d
        qs = np.where(Q > 0, Q, 1.0)
        self.hat = np.where(Q > 0, 2.0 / (qs * E), 0.0)
        self.q, self.qx = Q, QX
        self.real = bool(np.all(np.abs(E.imag) <= 1e-14 * np.abs(E.real)))
        if self.real:
            self.hat = self.hat.real

    def symmetric(self) -> Kernel:
        """The same grid with the real, symmetric compliance 2/(|q| Re E*): the storage
        modulus of each mode without its loss."""
        out = object.__new__(Kernel)
        out.shape, out.q, out.qx, out.real = self.shape, self.q, self.qx, True
        out.workers = self.workers
        out.material, out.velocity_m_s, out.dx_m = self.material, self.velocity_m_s, self.dx_m
        out.modulus = self.modulus.real.copy()
        qs = np.where(self.q > 0, self.q, 1.0)
        out.hat = np.where(self.q > 0, 2.0 / (qs * out.modulus), 0.0)
        return out

    def __call__(self, p: NDArray) -> NDArray:
        P = sfft.rfftn(p, workers=self.workers)
        return sfft.irfftn(self.hat * P, self.shape, workers=self.workers)

    def inverse(self, u: NDArray) -> NDArray:
        """The whole window's inverse |q| E*(q_x v)/2 (the mean dropped): the pressure of a
        displacement map in full contact."""
        return sfft.irfftn(self.inverse_hat * sfft.rfftn(u, workers=self.workers), self.shape,
                           workers=self.workers)

    @property
    def real_space(self) -> NDArray:
        """The periodic real-space kernel k(x): u = k ⊛ p."""
        if getattr(self, "_real_space", None) is None:
            self._real_space = sfft.irfftn(self.hat, self.shape, workers=self.workers)
        return self._real_space

    def sub_inverse_hat(self, m: int) -> NDArray:
        """The inverse's symbol |q| E*/2 on a periodic m × m sub-window of the same cells
        (kept: a Newton iteration asks for the same few sizes at every step)."""
        cache = self.__dict__.setdefault("_sub_inverse_hat", {})
        if m not in cache:
            Q, _, E = _moving_modulus(m, self.dx_m, 2, self.material, self.velocity_m_s)
            cache[m] = np.where(Q > 0, 0.5 * Q * (E.real if self.real else E), 0.0)
        return cache[m]

    @property
    def inverse_hat(self) -> NDArray:
        if getattr(self, "_inverse_hat", None) is None:
            self._inverse_hat = np.where(self.q > 0, 0.5 * self.q * self.modulus, 0.0)
        return self._inverse_hat






def _dense_is_cheaper(n: int, N: int, iterations: int, options: SolverOptions) -> bool:
    """Whether a dense LU of an n-point set costs less than ``iterations`` GMRES iterations
    on an N-point grid (a mild kernel needs ~10 iterations on a sphere's 1400 points at 128²,
    where the dense LU costs as much as 200)."""
    work = iterations * (N * math.log2(max(N, 2)) + options.iteration_overhead)
    return n <= options.dense_max and options.dense_cost * float(n) ** 3 < work


def _block(k: NDArray, rows: NDArray, cols: NDArray) -> NDArray:
    """The dense block [k(x_i − x_j)] of a periodic real-space convolution kernel ``k`` for
    the flat grid indices rows × cols.

    The points span a periodic extent e (per axis) of the window, so their offsets lie in
    (−e, e): with k laid out on a (2e − 1)-wide extended grid, the flat index of offset
    x_i − x_j is a_i − a_j + const for the points' flat positions a on that grid — one outer
    subtraction and one gather instead of a modulo per entry and axis."""
    both = np.concatenate([rows, cols])
    if k.ndim == 1:
        extents = [_circular_extent(np.bincount(both, minlength=k.size) > 0)]
        coords = [both]
    else:
        ny, nx = k.shape
        iy, ix = np.divmod(both, nx)
        extents = [_circular_extent(np.bincount(c, minlength=m) > 0)
                   for c, m in ((iy, ny), (ix, nx))]
        coords = [iy, ix]
    flat = np.zeros(both.size, dtype=np.int64)
    offsets = []
    stride, const = 1, 0
    for axis in reversed(range(k.ndim)):
        start, e = extents[axis]
        m = k.shape[axis]
        local = (coords[axis] - start) % m  # in [0, e)
        flat += local * stride
        const += (e - 1) * stride
        offsets.insert(0, np.arange(-(e - 1), e) % m)
        stride *= 2 * e - 1
    ext = k[np.ix_(*offsets)].ravel()  # k at every offset of (−e, e), row-major
    index_type = np.int32 if ext.size < 2**31 else np.int64
    a = (flat[:rows.size] + const).astype(index_type)
    b = flat[rows.size:].astype(index_type)
    return ext[np.subtract.outer(a, b)]


def _circular_extent(occupied: NDArray[np.bool_]) -> tuple[int, int]:
    """The shortest periodic interval (start, length) holding every True entry."""
    n = occupied.size
    on = np.flatnonzero(occupied)
    if on.size == 0:
        return 0, 0
    gaps = np.diff(np.concatenate([on, [on[0] + n]]))  # from each occupied index to the next
    k = int(np.argmax(gaps))
    start = int(on[(k + 1) % on.size])
    return start, n - int(gaps[k]) + 1


def _periodic_label(mask: NDArray[np.bool_]) -> tuple[NDArray, int]:
    """Connected pieces (8 neighbours) of a mask on a periodic grid: scipy's labels, with the
    pieces that touch across the window's edges joined; labels 1 … count."""
    from scipy import ndimage

    labels, count = ndimage.label(mask, structure=np.ones((3,) * mask.ndim))
    parent = np.arange(count + 1)

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for axis in range(mask.ndim):
        first = np.take(labels, 0, axis=axis)
        last = np.take(labels, -1, axis=axis)
        for shift in ((-1, 0, 1) if mask.ndim == 2 else (0,)):
            other = np.roll(last, shift) if mask.ndim == 2 else last
            a, b = np.atleast_1d(first).ravel(), np.atleast_1d(other).ravel()
            both = (a > 0) & (b > 0)  # the pieces that touch across this edge, once each
            for a_i, b_i in np.unique(np.stack([a[both], b[both]], axis=1), axis=0):
                ra, rb = root(a_i), root(b_i)
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([root(i) for i in range(count + 1)])
    _, dense = np.unique(roots, return_inverse=True)  # renumber 0 (background), 1, 2 …
    return dense[labels], int(dense.max())


def _tiled(labels: NDArray, limit: int) -> NDArray:
    """Labelled pieces (0: none) with those of more than ``limit`` points cut along square
    tiles of the window, halved until every cut piece fits (or the tiles reach 4 cells); the
    labels renumbered 1 … count.  A ring along a long contact edge falls into arcs."""
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    big = sizes > limit
    if not big.any():
        return labels
    shape = labels.shape
    cells = np.indices(shape)
    side = max(shape) // 2
    while True:
        per_axis = [-(-m // side) for m in shape]
        tile = np.ravel_multi_index(tuple(c // side for c in cells), per_axis)
        cut = np.where(big[labels], labels * math.prod(per_axis) + tile + sizes.size, labels)
        # renumbered, 0 (no piece) first
        cut = np.unique(np.concatenate([[0], cut.ravel()]), return_inverse=True)[1][1:]
        cut = cut.reshape(shape)
        if np.bincount(cut.ravel())[1:].max() <= limit or side <= 4:
            return cut
        side //= 2


class SetKernel:
    """The kernel between the points of a set C: u_C = K_CC p_C, exactly, by FFT on a sub-window.

    For two points of C the offset is shorter than C's (periodic) extent e along each axis, so
    the cyclic convolution on a zero-padded window of m ≥ 2e − 1 cells, with the window's
    periodic kernel k(d) put at the offsets |d| < e, equals the window's own for them.  For a
    compact contact (a sphere: e ≈ 2a) that window is a fraction of the whole one: 180² for a
    Hertz contact of radius 43 cells on 256².
    """

    def __init__(self, kernel: Kernel, mask: NDArray[np.bool_]) -> None:
        self.kernel, self.shape = kernel, kernel.shape
        self.idx = np.flatnonzero(mask.ravel())
        self.sub = None
        if mask.ndim != 2 or not self.idx.size:
            return
        ext = [_circular_extent(np.any(mask, axis=1 - a)) for a in (0, 1)]
        m = [sfft.next_fast_len(2 * e - 1, real=True) for _, e in ext]
        if m[0] * m[1] > 0.7 * mask.size:
            return  # little to gain over the whole window
        ny, nx = self.shape
        self.local = _to_sub(self.idx, self.shape, [start for start, _ in ext], m)
        # k at the offsets |d| < e, placed cyclically on the sub-window
        k_sub = np.zeros(m)
        dy = np.arange(-(ext[0][1] - 1), ext[0][1])
        dx = np.arange(-(ext[1][1] - 1), ext[1][1])
        k_sub[np.ix_(dy % m[0], dx % m[1])] = kernel.real_space[np.ix_(dy % ny, dx % nx)]
        self.sub = tuple(m)
        self.workers = fft_workers(self.sub)
        self.hat = sfft.rfftn(k_sub, workers=self.workers)

    def __call__(self, p_C: NDArray) -> NDArray:
        """u on C (flat, C's order) of the pressures p_C on C."""
        if self.sub is None:
            f = np.zeros(int(np.prod(self.shape)))
            f[self.idx] = p_C
            return self.kernel(f.reshape(self.shape)).ravel()[self.idx]
        f = np.zeros(self.sub[0] * self.sub[1])
        f[self.local] = p_C
        u = sfft.irfftn(self.hat * sfft.rfftn(f.reshape(self.sub), workers=self.workers),
                        self.sub, workers=self.workers)
        return u.ravel()[self.local]


class SetInverse:
    """An approximate inverse of the kernel restricted to a point set C, for preconditioning.

    The restriction of the whole-window inverse H = |q|E*/2 to C is exact only in full
    contact; the missing part is the coupling through the points outside C.  By the block
    inverse identity, (K_CC)⁻¹ = H_CC − H_CO (H_OO)⁻¹ H_OC exactly, O being every point
    outside C; this keeps the term for the ``options.band_width`` cells of O next to C (H
    decays like 1/r³), with a dense LU of H on each connected piece of that band (one per
    contact spot).  On a stiff moving-frame kernel (an SLS with E∞/E0 = 1000 near vτ/a = 1e-3)
    it takes GMRES on the converged contact set (256²) from 370 to 45 iterations with a 2-cell band
    (57 with 1 cell, 49 with 3, whose LU costs 3× more); it is used where the kernel is
    complex (an elastic set needs ~5 iterations without it).  With the band, H is applied on
    a periodic sub-window around the set (``self.options.crop_margin`` cells beyond the band; H is
    short-ranged, unlike K), a quarter of the window or less for a compact contact.  One
    application: two FFT pairs (of the sub-window) and the band's triangular solves.

    ``soft``: points (a mask disjoint from ``mask``, and their compliances λ > 0, m/Pa, in
    flat order) whose rows carry λ on the diagonal — the inverse is then that of
    (K + diag λ) on mask ∪ soft.  By the same identity, with O the band and the soft points,
    the soft points' 1/λ joins the diagonal of H_OO (λ → ∞ is a point outside, λ → 0 one of
    C): the edge rows of a Newton system (:func:`_newton_gmres`).

    ``single``: the band's LU in single precision, half the time of a 700-point LU and of its
    solves (4.9 against 8.6 ms, 0.10 against 0.22 ms).  Only for a flexible Krylov method
    (:func:`_gmres`) at tolerances well above 1e-7: SciPy's left-preconditioned GMRES stalls
    on the rounding of such an inverse before 1e-8 (measured on a many-spot contact).
    """

    def __init__(self, kernel: Kernel, mask: NDArray[np.bool_], band: bool = True,
                 soft: tuple[NDArray[np.bool_], NDArray] | None = None,
                 single: bool = False, options: SolverOptions = DEFAULT_OPTIONS) -> None:
        self.kernel, self.shape, self.options = kernel, kernel.shape, options
        self.precision = np.float32 if single else np.float64
        self.soft = soft if soft is not None and soft[0].any() else None
        core = mask if self.soft is None else mask | self.soft[0]
        self.idx = np.flatnonzero(core.ravel())
        self.lu = None
        if band and not kernel.real and self.idx.size:
            self._band(core)

    def _band(self, mask: NDArray[np.bool_]) -> None:
        from scipy.linalg import lu_factor

        grown, rings = mask.copy(), []
        # periodic dilation, one cell (4 neighbours) at a time
        for _ in range(self.options.band_width):
            grown = grown | np.logical_or.reduce(
                [np.roll(grown, s, axis=a) for a in range(grown.ndim) for s in (1, -1)])
            rings.append(grown & ~mask)
        if self.soft is not None:  # the soft points belong to the band
            rings = [ring | self.soft[0] for ring in rings] if rings else [self.soft[0]]
            mask = mask & ~self.soft[0]
        if not rings:
            return
        # the band in pieces, one per contact spot (a connected piece of the set with its
        # band), each with its own dense LU: H between spots, a few cells or more apart, is
        # left out (block Jacobi); a piece beyond options.band_max (a long edge) is cut into tiles
        ring = rings[-1]
        labels, _ = _periodic_label(ring | mask)
        labels[~ring] = 0
        labels = _tiled(labels, self.options.band_max)
        sizes = np.bincount(labels.ravel())[1:]
        keep = np.flatnonzero((sizes > 0) & (sizes <= self.options.band_max)) + 1
        if keep.size == 0:
            return
        flat = labels.ravel()
        bidx = np.flatnonzero(np.isin(flat, keep))
        self._window(grown)
        self.cidx, self.bidx = self._local(self.idx), self._local(bidx)
        h_real = sfft.irfftn(self.inv_hat, self.sub_shape, workers=fft_workers(self.sub_shape))
        order = flat[bidx]
        self.pieces = [np.flatnonzero(order == c) for c in keep]
        diag = np.zeros(bidx.size)
        if self.soft is not None:
            inv_lambda = np.zeros(flat.size)
            inv_lambda[np.flatnonzero(self.soft[0].ravel())] = 1.0 / self.soft[1]
            diag = inv_lambda[bidx]
        self.lu = []
        for i in self.pieces:
            block = _block(h_real, self.bidx[i], self.bidx[i])
            block[np.arange(i.size), np.arange(i.size)] += diag[i]
            self.lu.append(lu_factor(block.astype(self.precision), check_finite=False))

    def _window(self, grown: NDArray[np.bool_]) -> None:
        """The periodic sub-window on which H is applied, and H's symbol there."""
        self.origin, self.sub_shape = [0] * grown.ndim, list(self.shape)
        self.inv_hat = self.kernel.inverse_hat
        n = self.shape[-1]
        if grown.ndim != 2 or self.shape[0] != n:
            return
        extents = [_circular_extent(np.any(grown, axis=1 - a)) for a in (0, 1)]
        m = sfft.next_fast_len(max(e[1] for e in extents) + 2 * self.options.crop_margin, real=True)
        m += m % 2
        if 2 * m > n:
            return  # no gain over the whole window
        self.origin = [(start + length // 2 - m // 2) % n for start, length in extents]
        self.sub_shape = [m, m]
        self.inv_hat = self.kernel.sub_inverse_hat(m)

    def _local(self, flat: NDArray) -> NDArray:
        """Flat indices of the sub-window for flat indices of the window."""
        if len(self.shape) == 1:
            return flat
        return _to_sub(flat, self.shape, self.origin, self.sub_shape)

    def _H(self, f: NDArray) -> NDArray:
        shape = tuple(self.sub_shape)
        w = fft_workers(shape)
        return sfft.irfftn(self.inv_hat * sfft.rfftn(f.reshape(shape), workers=w), shape,
                           workers=w).ravel()

    def __call__(self, g: NDArray) -> NDArray:
        """The pressure on C (flat, in C's order) of the displacement residual g on C."""
        from scipy.linalg import lu_solve

        if self.lu is None:
            f = np.zeros(int(np.prod(self.shape)))
            f[self.idx] = g
            return self.kernel.inverse(f.reshape(self.shape)).ravel()[self.idx]
        f = np.zeros(int(np.prod(self.sub_shape)))
        f[self.cidx] = g
        y = self._H(f)
        f[:] = 0.0
        for i, lu in zip(self.pieces, self.lu, strict=True):
            b = self.bidx[i]
            f[b] = lu_solve(lu, y[b].astype(self.precision), check_finite=False)
        return y[self.cidx] - self._H(f)[self.cidx]


def _bordered(kernel: Kernel, idx: NDArray, load_row: float,
              k: NDArray | None = None) -> NDArray:
    """[K_CC −1; load_row·1ᵀ 0] from the periodic real-space kernel ``k`` (computed when not
    given), for the points idx."""
    if k is None:
        k = kernel.real_space
    n = idx.size
    A = np.empty((n + 1, n + 1))
    A[:n, :n] = _block(k, idx, idx)
    A[:n, n] = -1.0
    A[n, :n] = load_row
    A[n, n] = 0.0
    return A


def _gmres(matvec, psolve, b: NDArray, x0: NDArray | None = None, rtol: float = 1e-8,
           restart: int = 100, maxiter: int = 1000) -> tuple[NDArray, int, bool]:
    """Flexible GMRES(``restart``) with right preconditioning, for A x = b.

    Right-preconditioned, its residual is the true one, so it stops where ‖b − A x‖ ≤ rtol ‖b‖
    and not earlier or later (SciPy's ``gmres`` preconditions from the left and tests that
    residual, then the true one: on the Newton systems its solves overshot a forcing of 0.1
    to 0.003–0.06, 20 iterations a step against 13 to the forcing itself).  Flexible (the
    preconditioned vectors are kept), it stays exact where the preconditioner is applied in
    single precision.  Classical Gram–Schmidt, twice: one matrix product per pass instead of
    a Python loop over the basis.

    Returns
    -------
    x, the iterations (mat-vecs), and whether the tolerance was met.
    """
    n = b.size
    target = rtol * float(np.linalg.norm(b))
    x = np.zeros(n) if x0 is None else np.array(x0, dtype=float)
    r = b - matvec(x) if x.any() else b.copy()
    m = max(1, min(restart, n))
    V, Z = np.empty((m + 1, n)), np.empty((m, n))
    its = 0
    while True:
        beta = float(np.linalg.norm(r))
        if beta <= target or its >= maxiter:
            return x, its, beta <= target
        V[0] = r / beta
        R = np.zeros((m, m))  # the triangular factor of the rotated Hessenberg matrix
        g = np.zeros(m + 1)
        g[0] = beta
        rot = np.zeros((m, 2))
        k = 0
        for j in range(m):
            Z[j] = psolve(V[j])
            w = matvec(Z[j])
            basis = V[:j + 1]
            h = basis @ w
            w -= h @ basis
            h2 = basis @ w
            w -= h2 @ basis
            h += h2
            hn = float(np.linalg.norm(w))
            for i in range(j):  # the earlier Givens rotations
                c, s = rot[i]
                h[i], h[i + 1] = c * h[i] + s * h[i + 1], c * h[i + 1] - s * h[i]
            rho = math.hypot(h[j], hn)
            if rho == 0.0:  # a breakdown: A Z[j] lies in the basis, and adds nothing
                break
            c, s = h[j] / rho, hn / rho
            rot[j] = c, s
            h[j] = rho
            R[:j + 1, j] = h
            g[j + 1], g[j] = -s * g[j], c * g[j]
            its, k = its + 1, j + 1
            if abs(g[j + 1]) <= target or hn == 0.0 or its >= maxiter:
                break
            V[j + 1] = w / hn
        if k == 0:
            return x, its, False
        x += solve_triangular(R[:k, :k], g[:k], check_finite=False) @ Z[:k]
        r = b - matvec(x)


def _finish(kernel, surface, p, solver, t0, it, outer, residual, converged, warnings):
    u = kernel(p)
    h = surface.height_m
    on = p > 0
    # the approach that makes the mean gap over the contact zero: u = h + c there
    c = float(np.mean((u - h)[on])) if on.any() else float(np.min(u - h))
    gap = u - h - c
    approach = float(-c + h.max() - 0.0) if on.any() else 0.0
    return ContactSolution(pressure_Pa=p, gap_m=gap, displacement_m=u - c, contact=on,
                           mean_pressure_Pa=float(p.mean()), contact_fraction=float(on.mean()),
                           approach_m=approach, converged=bool(converged), iterations=int(it),
                           outer_iterations=int(outer), residual=float(residual),
                           solver=solver, wall_time_s=time.perf_counter() - t0,
                           warnings=warnings)


def polonsky_keer(surface: Surface, kernel: Kernel, mean_pressure_Pa: float, tol: float = 1e-8,
                  max_iterations: int = 10000, p0: NDArray | None = None) -> ContactSolution:
    """Elastic contact by Polonsky–Keer conjugate gradients (symmetric operators only)."""
    t0 = time.perf_counter()
    h = surface.height_m
    allowed = surface.contact_allowed
    N = h.size
    W = mean_pressure_Pa * N
    p = np.where(allowed, mean_pressure_Pa / max(allowed.mean(), 1e-300), 0.0) if p0 is None \
        else np.where(allowed, np.clip(p0, 0, None), 0.0)
    if p.sum() <= 0:
        p = np.where(allowed, 1.0, 0.0)
    p *= W / p.sum()
    t = np.zeros_like(p)
    scale = max(float(np.ptp(h)), 1e-300)
    G_old, delta = 1.0, 0.0
    err, converged, k = np.inf, False, 0
    while k < max_iterations:
        k += 1
        u = kernel(p)
        g = u - h
        on = p > 0
        g = g - g[on].mean()
        G = float(np.sum(g[on] ** 2))
        t = np.where(on, g + delta * (G / G_old) * t, 0.0)
        G_old = G
        r = kernel(t)
        r = r - r[on].mean()
        den = float(np.sum(r[on] * t[on]))
        # a vanishing gradient on the set is convergence, not a step: its rounding-level
        # denominator (−4e-71 on a 2-column stripe contact of a y-invariant sinusoid) made a
        # step of 1e30 and emptied the set
        flat = G <= (1e-12 * scale) ** 2 * max(int(on.sum()), 1)
        tau = float(np.sum(g[on] * t[on]) / den) if den > 0 and not flat else 0.0
        p_old = p
        p = np.where(on, p - tau * t, 0.0)
        p = np.clip(p, 0.0, None)
        J = allowed & (p == 0) & (g < 0)
        delta = 0.0 if J.any() else 1.0
        p = np.where(J, p - tau * g, p)
        s = p.sum()
        if s <= 0:
            break
        p *= W / s
        err = float(np.sum(np.abs(p - p_old)) / W)
        if err < tol:
            converged = True
            break
    warnings = [] if converged else [f"Polonsky–Keer did not reach tol {tol:g} in {k} "
                                     f"iterations (last change {err:.2g})"]
    return _finish(kernel, surface, p, "polonsky-keer", t0, k, 0, err, converged, warnings)


def loss_dominance(kernel: Kernel, pressure_Pa: NDArray) -> float:
    """How much the loss modulus matters where a pressure map lives: the elastic energy of
    the pressure with the storage modulus Re E* over that with |E*|, each mode weighted by
    |p̃(q)|²/|q|.  1 for an elastic or slow/fast (relaxed/glassy) contact; large where
    E'' ≫ E' at the contact's scales."""
    P2 = np.abs(sfft.rfftn(pressure_Pa, workers=kernel.workers)) ** 2
    w = np.where(kernel.q > 0, P2 / np.where(kernel.q > 0, kernel.q, 1.0), 0.0)
    den = float(np.sum(w / np.abs(kernel.modulus)))
    return float(np.sum(w / kernel.modulus.real)) / den if den > 0 else 1.0


def _coarsened(surface: Surface) -> Surface:
    """The same window on a grid half as fine: heights and slopes averaged over 2 × 2 cells
    (whose centres are the coarse cell centres), contact allowed where any fine cell allows it."""
    n = surface.x_m.size
    x = surface.x_m.reshape(-1, 2).mean(axis=1)
    if surface.ndim == 1:
        def block(a):
            return a.reshape(-1, 2).mean(axis=1)

        allowed = surface.contact_allowed.reshape(-1, 2).any(axis=1)
        return Surface(x, None, block(surface.height_m), block(surface.slope_x), allowed,
                       surface.kind)

    def block(a):
        return a.reshape(n // 2, 2, n // 2, 2).mean(axis=(1, 3))

    allowed = surface.contact_allowed.reshape(n // 2, 2, n // 2, 2).any(axis=(1, 3))
    return Surface(x, x.copy(), block(surface.height_m), block(surface.slope_x), allowed,
                   surface.kind)


def _prolonged(p: NDArray) -> NDArray:
    """A coarse-grid map on the grid twice as fine (each coarse cell to its 2 × 2 cells)."""
    out = np.repeat(p, 2, axis=-1)
    return np.repeat(out, 2, axis=0) if p.ndim == 2 else out




def _half_grid(surface: Surface, kernel: Kernel, mean_pressure_Pa: float, tol: float,
               max_outer: int = 60, max_krylov: int = 3000, newton: bool = False,
               coarse_start: NDArray | None = None,
               options: SolverOptions = DEFAULT_OPTIONS) -> ContactSolution | None:
    """The same problem on the grid half as fine (:func:`_coarsened`) at a loose tolerance,
    or None where the grid is odd or would fall below ``options.coarse_min``.  ``newton``: straight
    to the Newton rescue there (the fine grid's set cycled, so the half grid's would too),
    from ``coarse_start`` (the half grid's Re E* contact) when it is at hand."""
    n = surface.x_m.size
    if n % 2 or n // 2 < options.coarse_min:
        return None
    coarse = _coarsened(surface)
    ck = Kernel(coarse, kernel.material, kernel.velocity_m_s)
    tol = max(tol, 1e-4)
    if not newton:
        return active_set(coarse, ck, mean_pressure_Pa, tol, max_outer, max_krylov,
                          options=options)
    p0 = coarse_start if coarse_start is not None else \
        polonsky_keer(coarse, ck.symmetric(), mean_pressure_Pa, tol=1e-3).pressure_Pa
    # the coarse level's own exact finish pays where the next level is costly: from 256² on
    # (512² at vτ/a = 3e-4: 7 fine Newton steps instead of 9, 12 % faster; on 128² and 256²
    # the finish of their coarser levels cost 5–10 %)
    fin, *_ = _newton_rescue(coarse, ck, mean_pressure_Pa, tol, max_outer, max_krylov, p0,
                             finish=coarse.height_m.size >= options.large_grid,
                             options=options)
    return fin


def _start(surface: Surface, kernel: Kernel, mean_pressure_Pa: float,
           tol: float, options: SolverOptions = DEFAULT_OPTIONS
           ) -> tuple[NDArray, ContactSolution | None, bool]:
    """A starting pressure for the active set, the half-grid solution when it was used, and
    whether the contact set is better found by the Newton ladder at once.

    The elastic contact with the storage modulus Re E* (a symmetric kernel, solved fast by
    Polonsky–Keer) is a slightly too large set that the active set shrinks in a few updates
    (measured: 4 updates instead of 29 from |E*| on a stiff SLS at low speed).  Where the
    loss modulus matters at the contact's own scale (near the loss peak) that set is far too
    large — up to 11× the area for an SLS with E∞/E0 = 1000 — and the active set would shrink
    it by a fringe per update (24 updates).  That is detected by :func:`loss_dominance` of
    that start exceeding ``options.loss_dominance``; the start is then the viscoelastic solution on
    the
    grid half as fine (recursively, at a loose tolerance), which is off by about a coarse
    cell along the edge.

    The test is made on the half grid's Re E* contact where there is one (the measure is a
    property of the contact's scales: the same to 3 digits on 64², 128² and 256² spheres),
    so a loss-dominated start never solves the fine grid's; otherwise the fine grid's
    Polonsky–Keer starts from it (half the iterations).

    Where the loss matters moderately (``options.loss_shift`` < measure ≤
    ``options.loss_dominance``, from
    ``options.loss_shift_large`` on grids of ``options.large_grid`` points or more) the
    Re E* set is a little too large and displaced (the loss moves the contact forward); the
    active set shrinks such a set a fringe per update and, on a stiff solid, cycles (E∞/E0 =
    1000 at vτ/a = 3e-4: 10 updates on 128², a misplaced start on 256²).  The Newton ladder —
    Fischer–Burmeister on the coarsest grid from its Re E* contact, on each finer one from
    the prolonged solution, the active set finishing — is then the start (measured against
    the active set: 3e-4 on 256² 0.80 → 0.53 s and on 128² 0.57 → 0.15 s; E∞/E0 = 10 at
    vτ/a = 0.1 and 1 1.2–1.7× faster; at 0.03, 1.6× slower on 128²).
    """
    pk_tol = max(tol, 1e-3)
    shift = (options.loss_shift_large if surface.height_m.size >= options.large_grid
             else options.loss_shift)
    guess = None
    n = surface.x_m.size
    if not kernel.real and n % 2 == 0 and n // 2 >= options.coarse_min:
        coarse = _coarsened(surface)
        ck = Kernel(coarse, kernel.material, kernel.velocity_m_s)
        p_c = polonsky_keer(coarse, ck.symmetric(), mean_pressure_Pa, tol=pk_tol).pressure_Pa
        loss = loss_dominance(ck, p_c)
        if loss > options.loss_dominance:
            half = _half_grid(surface, kernel, mean_pressure_Pa, tol, options=options)
            return np.where(surface.contact_allowed, _prolonged(half.pressure_Pa), 0.0), half, \
                False
        if loss > shift:
            half = _half_grid(surface, kernel, mean_pressure_Pa, tol, newton=True,
                              coarse_start=p_c, options=options)
            if half is not None and half.converged:
                return np.where(surface.contact_allowed, _prolonged(half.pressure_Pa), 0.0), \
                    half, True
        guess = _prolonged(p_c)
    p_re = polonsky_keer(surface, kernel.symmetric(), mean_pressure_Pa, tol=pk_tol,
                         p0=guess).pressure_Pa
    newton = not kernel.real and shift < loss_dominance(kernel, p_re) <= options.loss_dominance
    return p_re, None, newton


def _newton_gmres(kernel: Kernel, idx: NDArray, da: NDArray, db: NDArray, kappa: float,
                  k0: float, rhs: NDArray, rtol: float,
                  options: SolverOptions = DEFAULT_OPTIONS) -> tuple[NDArray, int]:
    """GMRES on the Fischer–Burmeister Newton system [da + db K/κ, −db/κ; 1ᵀ/N, 0] over the
    points idx.  Scaled by κ/db, a row is the kernel plus λ = κ da/db ≥ 0 on the diagonal.
    Preconditioner: the rows with λ < K(0) (the contact's interior, where the kernel
    dominates) count as λ = 0, those with λ up to ``options.soft_max`` K(0) (the edge, where
    complementarity is mixed) keep their λ, and together they get the inverse of
    (K + diag λ) on their points (:class:`SetInverse` with soft points: on the 1e-3 and 3e-4
    sets of an SLS with E∞/E0 = 1000 on 256², 20 % fewer iterations than with the edge rows
    on their diagonal, half as many on the first step).  The rest (nearly out of contact,
    λ → ∞) get their diagonal da + db K(0)/κ.  Soft rows from 0.1 K(0) take 256²'s 1e-3
    solve from 153 to 99 iterations but 512²'s from 221 to 444 (its longer edge's band then
    outgrows ``options.band_max``); beyond 30 K(0) the truncated band cannot cancel the rows' large
    scaled residuals (with 1e6 a many-spot contact took 800 iterations a step, not 35)."""
    shape = kernel.shape
    N, n = int(np.prod(shape)), idx.size
    lam = kappa * da / db  # ≥ 0: da, db ≤ 0, db < 0 on idx
    krow = lam < k0
    srow = ~krow & (lam < options.soft_max * k0)
    iC = np.flatnonzero(krow | srow)  # the rows of the set's inverse
    iK, iB = np.flatnonzero(krow), np.flatnonzero(~krow & ~srow)
    mask = np.zeros(N, dtype=bool)
    mask[idx[krow]] = True
    soft = np.zeros(N, dtype=bool)
    soft[idx[srow]] = True
    # the soft points' λ in flat order (idx is sorted, so idx[srow] is)
    inverse = SetInverse(kernel, mask.reshape(shape), soft=(soft.reshape(shape), lam[srow]),
                         single=True, options=options)
    diag_B = da[iB] + db[iB] * k0 / kappa

    on = np.zeros(N, dtype=bool)
    on[idx] = True
    K_S = SetKernel(kernel, on.reshape(shape))

    def mv(z):
        Kf = K_S(z[:n])
        return np.concatenate([da * z[:n] + db * (Kf - z[n]) / kappa, [z[:n].sum() / N]])

    def pre(r):
        x = np.zeros(n + 1)
        x[iB] = r[iB] / diag_B
        g = r[iC] * kappa / db[iC]  # the kernel rows as displacement residuals
        rm = float(g.mean()) if iC.size else 0.0
        x[iC] = inverse(g - rm) if iC.size else g
        # the load row fixes the mean of the contact's (λ = 0) pressures
        y = x[iK]
        x[iK] = y - y.mean() + (r[n] - (x[:n].sum() - y.sum()) / N) * N / max(iK.size, 1)
        x[n] = -rm
        return x

    # flexible GMRES keeps two sets of `restart` vectors of the system's size: ~200 MB at most
    restart = int(min(n + 1, 150, max(30, 1.25e7 // (n + 1))))
    d, its, _ = _gmres(mv, pre, rhs, rtol=rtol, restart=restart, maxiter=1500)
    return d, its


def fischer_burmeister(surface: Surface, kernel: Kernel, mean_pressure_Pa: float,
                       p0: NDArray, tol: float = 1e-6, max_newton: int = 80,
                       settle: float | None = None,
                       options: SolverOptions = DEFAULT_OPTIONS
                       ) -> tuple[NDArray, int, int, float, str]:
    """Semismooth Newton on the Fischer–Burmeister form of the contact problem.

    Complementarity p ≥ 0, w ≥ 0, p·w = 0 (w = gap/κ, κ the median compliance, so that w is
    a pressure) is written φ(p, w) = √(p² + w²) − p − w = 0 at every point, with the load as
    one linear row; Newton steps on φ with a backtracking line search on ½‖φ‖² are globally
    convergent for this problem (the compliance has a positive-definite symmetric part, so it
    is a P-matrix), where active-set updates can cycle.  Points with p = 0 and w > 0 drop out
    of the Newton system; the rest is solved densely from the real-space kernel up to
    ``options.newton_dense_max`` points, by preconditioned GMRES (:func:`_newton_gmres`) beyond.
    Used to
    find the contact set, which the active set then finishes exactly: with ``settle``, it
    stops once rms φ is below ``settle`` (of the load) and a step changed at most a fraction
    ``options.settle_change`` of the set {p > w} (measured: the set is then exact, or a few points
    off that the finish's first update corrects, 3–4 of 11 steps earlier).

    Returns
    -------
    pressure, Newton steps, GMRES iterations, rms φ / mean pressure, and why it stopped
    (``converged``, ``set settled``, ``line search`` or ``steps``).
    """
    h, allowed = surface.height_m, surface.contact_allowed
    N, shape = h.size, h.shape
    k_real = kernel.real_space
    kappa = float(np.median(np.abs(kernel.hat[kernel.q > 0])))
    p = np.where(allowed, np.clip(p0, 0.0, None), 0.0)
    p *= mean_pressure_Pa * N / p.sum()
    u = kernel(p)
    c = float(np.mean((u - h)[p > 0]))

    def state(p, u, c):
        w = (u - h - c) / kappa
        r = np.hypot(p, w)
        return w, np.where(allowed, r - p - w, 0.0), r

    w, phi, r = state(p, u, c)
    psi = 0.5 * float(np.sum(phi**2))
    why, steps, krylov = "steps", 0, 0
    support = None
    while steps < max_newton:
        res = math.sqrt(2 * psi / N) / mean_pressure_Pa
        if res < tol:
            why = "converged"
            break
        # the set {p > w} is what the active set needs: once a step leaves it (nearly)
        # unchanged near the solution, the remaining (linearly converging) steps only refine
        # the pressures that the active set's exact solve gives anyway (E∞/E0 = 1000 at
        # vτ/a = 3e-4 on 256²: the step that moved the last 2 of 4500 points, and the one
        # that confirmed it, cost more than the finish's correction)
        was, support = support, allowed & (p > w)
        if settle is not None and res < settle and was is not None \
                and np.count_nonzero(was != support) <= options.settle_change * support.sum():
            why = "set settled"
            break
        rs = np.where(r > 0, r, 1.0)
        edge = 1.0 / math.sqrt(2.0) - 1.0  # a generalized derivative at p = w = 0
        da = np.where(r > 0, p / rs - 1.0, edge)
        db = np.where(r > 0, w / rs - 1.0, edge)
        idx = np.flatnonzero((allowed & (np.abs(db) > 1e-14)).ravel())
        n = idx.size
        dai, dbi = da.ravel()[idx], db.ravel()[idx]
        rhs = np.concatenate([-phi.ravel()[idx], [mean_pressure_Pa - p.mean()]])
        if n <= options.newton_dense_max:
            A = _bordered(kernel, idx, 1.0 / N, k_real)
            A[:n] *= dbi[:, None] / kappa
            A[np.arange(n), np.arange(n)] += dai
            d = np.linalg.solve(A, rhs)
        else:  # inexact Newton: the forcing term follows the residual
            d, its = _newton_gmres(kernel, idx, dai, dbi, kappa, float(k_real.flat[0]), rhs,
                                   rtol=min(options.newton_forcing, max(res, 1e-6)),
                                   options=options)
            krylov += its
        dp = np.zeros(N)
        dp[idx] = d[:n]
        dp = dp.reshape(shape)
        du, dc = kernel(dp), d[n]
        t = 1.0
        while True:
            trial = state(p + t * dp, u + t * du, c + t * dc)
            psi_t = 0.5 * float(np.sum(trial[1] ** 2))
            if psi_t <= (1.0 - 1e-4 * t) * psi or t < 1e-8:
                break
            t *= 0.5
        if t < 1e-8:
            why = "line search"
            break
        p, u, c = p + t * dp, u + t * du, c + t * dc
        (w, phi, r), psi = trial, psi_t
        steps += 1
    return p, steps, krylov, math.sqrt(2 * psi / N) / mean_pressure_Pa, why


def _newton_rescue(surface: Surface, kernel: Kernel, mean_pressure_Pa: float, tol: float,
                   max_outer: int, max_krylov: int, p0: NDArray,
                   half: ContactSolution | None = None, finish: bool = True,
                   options: SolverOptions = DEFAULT_OPTIONS):
    """The contact set by :func:`fischer_burmeister`, finished by the active set.

    The Newton system grows with its start's support, so it starts from the (itself
    rescued, if need be) solution on the half grid — ``half`` when the start already solved
    it — where the grid allows, else from ``p0``.  Returns the finishing active set's
    solution and the Newton record (steps, Krylov iterations, residual, why it stopped).
    Without ``finish`` (a coarse level of the Newton ladder below ``options.large_grid``, whose
    solution is only the next level's start) the Newton iterate itself, converged where its
    set settled."""
    t0 = time.perf_counter()
    if half is None:
        half = _half_grid(surface, kernel, mean_pressure_Pa, tol, max_outer, max_krylov,
                          newton=True, options=options)
    fb_start = p0
    if half is not None and half.converged:
        fb_start = np.where(surface.contact_allowed, _prolonged(half.pressure_Pa), 0.0)
    p_fb, steps, krylov, res, why = fischer_burmeister(surface, kernel, mean_pressure_Pa,
                                                       fb_start, settle=options.settle,
                                                       options=options)
    # the Newton iterate's support as the start; tiny pressures are noise of the smoothed
    # complementarity, not contact
    start = np.where(p_fb > 1e-6 * p_fb.max(), p_fb, 0.0)
    if not finish:
        return _finish(kernel, surface, start, "fischer-burmeister", t0, steps + krylov, 0, res,
                       why in ("converged", "set settled"), []), steps, krylov, res, why
    fin = active_set(surface, kernel, mean_pressure_Pa, tol, max_outer, max_krylov, p0=start,
                     rescue=False, options=options)
    return fin, steps, krylov, res, why


def active_set(surface: Surface, kernel: Kernel, mean_pressure_Pa: float, tol: float = 1e-8,
               max_outer: int = 60, max_krylov: int = 3000,
               p0: NDArray | None = None, rescue: bool = True,
               options: SolverOptions = DEFAULT_OPTIONS) -> ContactSolution:
    """Contact for a non-symmetric (moving-frame viscoelastic) operator: active set + GMRES.

    Should the set not settle on a non-symmetric kernel (``rescue``), the contact set is found
    by :func:`fischer_burmeister` from the half grid's solution and the active set finishes
    from it (``rescue=False``: then the band preconditioner from the first solve, at the full
    tolerance, warm-started from ``p0``).  When the start already solved the half grid and
    that needed the rescue, the set updates are skipped."""
    t0 = time.perf_counter()
    h = surface.height_m
    allowed = surface.contact_allowed
    N = h.size
    half = None
    if p0 is None or not np.any(p0 > 0):
        p0, half, newton = _start(surface, kernel, mean_pressure_Pa, tol, options=options)
        # a half grid whose own set cycled predicts the same here: straight to the Newton
        # rescue, as where the start's set is displaced by the loss (the Newton ladder)
        direct = rescue and (newton or (half is not None
                                        and half.solver.endswith("fischer-burmeister")))
    else:
        direct = newton = False
    C = allowed & (p0 > 0)
    if not C.any():  # a start without contact (a failed start): the highest allowed points
        C = allowed & (h >= np.max(np.where(allowed, h, -np.inf)))
        p0 = np.where(C, mean_pressure_Pa * N / max(int(C.sum()), 1), 0.0)
    iters, residual, krylov_ok = 0, 0.0, True
    # with a rescue to hand, a set whose GMRES solves crawl goes to it early (the largest
    # converging case measured, E∞/E0 = 1000 at vτ/a = 1e-4 on 256², used 168); without, all
    budget = options.krylov_budget if rescue and not kernel.real else 3 * max_krylov
    z_prev = None
    last_iterations = options.first_iterations
    p = np.zeros(h.shape)
    history: list[int] = []
    best_wrong, best_at, stalled = 1 << 62, 0, False
    first_join = 0  # penetrating points after the first solve, when points also had tension
    misplaced = False
    converged = False
    outer = 0
    kappa = float(np.median(np.abs(kernel.hat[kernel.q > 0])))  # balances the load row
    loose = max(tol, 1e-4) if tol < 1e-4 else None
    banded = not rescue and not kernel.real  # the finish of a rescue: a known stiff set
    if banded:
        # the set comes from the Newton iteration and is (nearly) right: solve it at the
        # full tolerance at once, from the Newton pressures and their approach
        loose = None
        u0 = kernel(np.where(C, p0, 0.0))
        z_prev = np.concatenate([p0[C].ravel(), [float(np.mean((u0 - h)[C]))]])
    while outer < max_outer and not direct:
        outer += 1
        idx = np.flatnonzero(C.ravel())
        n = idx.size

        K_C = SetKernel(kernel, C)

        def mv(z, n=n, K_C=K_C):
            return np.concatenate([K_C(z[:n]) - z[n], [kappa * z[:n].sum() / N]])

        # dense where its LU costs less than the GMRES iterations the last solve took
        dense = _dense_is_cheaper(n, N, last_iterations, options)
        inverse = [None if dense else SetInverse(kernel, C, band=banded, options=options)]

        def pre(r, n=n, inverse=inverse):
            # the exact inverse of the bordered operator in full contact: the mean-free part
            # of the displacement residual gives the pressure's variation, the load row its
            # mean, and the residual's mean the approach
            rm = float(r[:n].mean())
            g = inverse[0](r[:n] - rm)
            g += r[n] / kappa * N / n - g.mean()
            return np.concatenate([g, [-rm]])

        A = LinearOperator((n + 1, n + 1), matvec=mv, dtype=float)
        M = LinearOperator((n + 1, n + 1), matvec=pre, dtype=float)
        count = [0]

        def cb(_, count=count):
            count[0] += 1

        rhs = np.concatenate([h.ravel()[idx], [kappa * mean_pressure_Pa]])
        if dense:
            # a small contact set: the bordered matrix from the real-space kernel, solved
            # directly (cheaper than Krylov there, and immune to the operator's non-normality)
            z = np.linalg.solve(_bordered(kernel, idx, kappa / N, kernel.real_space), rhs)
            residual = float(np.linalg.norm(mv(z) - rhs) / np.linalg.norm(rhs))
            iters += 1
            loose = None
        else:
            # GMRES keeps `restart` vectors of the contact set's size: bound them to ~200 MB
            restart = int(min(n + 1, 200, max(30, 2.5e7 // (n + 1))))
            z = z_prev
            # inexact while the set still moves (a loose solve tells who leaves and who
            # joins), the full tolerance once it has settled
            rtol = tol if loose is None else loose
            for _ in range(4):  # GMRES tests the preconditioned residual: check the true one
                # the band costs an LU per set and two more FFTs per iteration: a complex
                # kernel tries the plain inverse for options.band_after iterations first
                plain = not banded and not kernel.real
                cap = max(1, min(max_krylov, budget - iters - count[0]) // restart)
                before = count[0]
                z, info = gmres(A, rhs, x0=z, rtol=rtol,
                                restart=min(restart, options.band_after) if plain else restart,
                                maxiter=1 if plain else cap, M=M, callback=cb,
                                callback_type="pr_norm")
                residual = float(np.linalg.norm(mv(z) - rhs) / np.linalg.norm(rhs))
                if residual <= 10 * rtol:
                    break
                if plain:
                    if count[0] - before >= options.band_after:  # it crawls (a stiff set): the band
                        banded = True  # from here on
                        inverse[0] = SetInverse(kernel, C, options=options)
                elif info > 0:  # the iteration cap spent
                    break
            iters += count[0]
            last_iterations = max(count[0], 1)
            if iters > budget:
                krylov_ok = False
                break
        krylov_ok = residual <= 10 * tol or (dense and residual < 1e-10)
        c = z[n]
        p = np.zeros(N)
        p[idx] = z[:n]
        p = p.reshape(h.shape)
        gap = kernel(p) - h - c
        scale = max(float(np.ptp(h)), 1e-300)
        leave = C & (p < 0)
        join = allowed & ~C & (gap < -tol * scale)
        history.append(int(C.sum()))
        n_join = int(join.sum())
        wrong = int(leave.sum()) + n_join
        if wrong == 0:
            if loose is not None:  # settled at the loose tolerance: confirm at the full one
                loose = None
                z_prev = z
                best_wrong = 1 << 62  # the full tolerance's count starts afresh
                continue
            converged = krylov_ok
            break
        # a start set that is misplaced, not merely too large: shrinking it (the first leave
        # step) pushes penetration elsewhere, several times more of it; leave-first updates
        # move such a set a fringe at a time and end up cycling (measured over 52 runs: the
        # growth, in units of options.misplaced × the first count + 0.5 % of the set, is ≤ 0.4 where
        # the set settled and 1.6–3.1 where it cycled)
        if (rescue and not kernel.real and outer == 2 and first_join and leave.any()
                and n_join >= options.misplaced * first_join + 0.005 * C.sum()):
            stalled = misplaced = True
            break
        if outer == 1 and leave.any():
            first_join = n_join
        if wrong < best_wrong:
            best_wrong, best_at = wrong, outer
        elif outer - best_at >= options.patience:  # cycling: the wrong points stopped falling
            stalled = True
            break
        # points with tension leave first; penetrating points join only once none leaves
        # (moving both at once can cycle on a stiff moving-frame operator)
        C = C & ~leave if leave.any() else C | join
        # warm start: the pressures of the points that stay, the same approach
        nidx = np.flatnonzero(C.ravel())
        z_prev = np.concatenate([p.ravel()[nidx], [c]])
    warnings = []
    if direct:
        warnings.append("active set: skipped, as the loss displaces the start's set (Newton "
                        "ladder)" if newton else "active set: skipped, as the half grid's set "
                        "cycled")
    elif not converged:
        if iters > budget:
            why = f"the Krylov budget ({budget} iterations) is spent"
        elif not krylov_ok:
            why = "the Krylov solves did not converge"
        elif misplaced:
            why = (f"the start's set is misplaced: shrinking it raised the penetrating points "
                   f"from {first_join} to {n_join} (sizes {history})")
        elif stalled:
            why = (f"the contact set cycles: {options.patience} updates without fewer wrong points "
                   f"(sizes {history[-4:]}; best {best_wrong} points with tension or "
                   f"penetration)")
        else:
            why = f"the contact set still changed after {outer} updates (sizes {history[-4:]})"
        loss = loss_dominance(kernel, p)
        why += f"; energy-weighted |E*|/E' = {loss:.2f} at this contact's scales"
        if loss > 1.2:
            why += (" (the loss modulus matters: the moving-frame operator is far from "
                    "symmetric and the trial sets' pressures swing to large tension, as for a "
                    "standard linear solid with E∞/E0 = 1000 near vτ/a = 1e-3)")
        warnings.append(f"active set: {why}")
    p = np.clip(p, 0.0, None)
    if not converged and rescue and not kernel.real:
        fin, steps, fb_krylov, fb_res, fb_why = _newton_rescue(
            surface, kernel, mean_pressure_Pa, tol, max_outer, max_krylov, p0, half,
            options=options)
        note = (f"after {fin.outer_iterations} set updates from {steps} Fischer–Burmeister "
                f"Newton steps (rms φ {fb_res:.1e} of the load, {fb_why})")
        return replace(fin, solver="active-set gmres + fischer-burmeister",
                       iterations=iters + fin.iterations + steps + fb_krylov,
                       outer_iterations=outer + fin.outer_iterations,
                       wall_time_s=time.perf_counter() - t0,
                       warnings=[] if fin.converged else
                       warnings + [w + "; " + note for w in fin.warnings])
    return _finish(kernel, surface, p, "active-set gmres", t0, iters, outer, residual,
                   converged, warnings)


def solve_contact(surface: Surface, material: Prony, mean_pressure_Pa: float,
                  velocity_m_s: float = 0.0, tol: float = 1e-8,
                  p0: NDArray | None = None, method: str = "auto",
                  options: SolverOptions = DEFAULT_OPTIONS) -> ContactSolution:
    """Load-controlled contact.

    ``method="auto"``: the active-set GMRES solver (its preconditioner, the whole-window
    inverse, makes it 2× faster than Polonsky–Keer on an elastic 1024² Hertz problem), with
    Polonsky–Keer taking over should an elastic active set not settle; 1-D elastic profiles go
    to Polonsky–Keer directly.  ``"polonsky-keer"`` or ``"active-set"`` force one.

    Parameters
    ----------
    surface
        The rigid surface (its grid is the solver's).
    material
        The rubber (a term-less :class:`~pipeline.materials.Prony` is elastic).
    mean_pressure_Pa
        Load per nominal area, Pa (> 0).
    velocity_m_s
        Sliding speed of the rubber along +x relative to the surface, m/s.
    tol
        Relative tolerance (pressure change for Polonsky–Keer, Krylov residual for GMRES).
    p0
        A previous pressure map to start from (warm start across loads or speeds).
    method
        ``auto``, ``polonsky-keer`` or ``active-set``.
    """
    if method not in ("auto", "polonsky-keer", "active-set"):
        raise ValueError(f"unknown method {method!r}")
    if not mean_pressure_Pa > 0:
        from pipeline.errors import InputError

        raise InputError(f"the mean pressure must be > 0, got {mean_pressure_Pa:g} Pa")
    kernel = Kernel(surface, material, velocity_m_s)
    if method == "polonsky-keer" or (method == "auto" and kernel.real and surface.ndim == 1):
        if not kernel.real:
            from pipeline.errors import InputError

            raise InputError("Polonsky–Keer needs a real modulus (elastic, or no sliding)")
        return polonsky_keer(surface, kernel, mean_pressure_Pa, tol, p0=p0)
    sol = active_set(surface, kernel, mean_pressure_Pa, tol, p0=p0, options=options)
    if not sol.converged and kernel.real and method == "auto":  # the robust elastic fallback
        pk = polonsky_keer(surface, kernel, mean_pressure_Pa, tol, p0=sol.pressure_Pa)
        pk.warnings.insert(0, "active set did not converge; Polonsky–Keer took over")
        return pk
    return sol


__all__ = ["ContactSolution", "Kernel", "active_set", "polonsky_keer", "solve_contact"]
