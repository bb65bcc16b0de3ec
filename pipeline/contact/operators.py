"""Operators of the spectral contact problem: the moving-frame kernel and its restrictions.

:class:`Kernel` applies the surface compliance ũ(q) = 2p̃(q)/(|q| E*(q_x v)) on the periodic
window by FFTs; :class:`SetKernel` applies it exactly on a contact set (on a zero-padded
sub-window twice the set's extent); :class:`SetInverse` approximates the inverse of the set's
operator by the whole window's inverse corrected on the exterior band next to the set (the
block inverse identity, exact with the whole exterior); :func:`_bordered` assembles the dense
bordered system of a small set; :func:`loss_dominance` measures how far from symmetric the
kernel is where a pressure map lives.  The solvers (:mod:`pipeline.contact.solver`,
:mod:`pipeline.contact.newton`) compose them.
"""

from __future__ import annotations

import math
import os

import numpy as np
from numpy.typing import NDArray
from scipy import fft as sfft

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

def loss_dominance(kernel: Kernel, pressure_Pa: NDArray) -> float:
    """How much the loss modulus matters where a pressure map lives: the elastic energy of
    the pressure with the storage modulus Re E* over that with |E*|, each mode weighted by
    |p̃(q)|²/|q|.  1 for an elastic or slow/fast (relaxed/glassy) contact; large where
    E'' ≫ E' at the contact's scales."""
    P2 = np.abs(sfft.rfftn(pressure_Pa, workers=kernel.workers)) ** 2
    w = np.where(kernel.q > 0, P2 / np.where(kernel.q > 0, kernel.q, 1.0), 0.0)
    den = float(np.sum(w / np.abs(kernel.modulus)))
    return float(np.sum(w / kernel.modulus.real)) / den if den > 0 else 1.0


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
