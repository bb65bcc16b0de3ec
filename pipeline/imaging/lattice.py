"""The marker lattice: fit it on the reference image, then index every dot of every frame.

Near the contact a marker moves by one or two pitches, so the nearest site of the rigidly
moved lattice is often the wrong one.  Indexing therefore never relies on nearest sites alone:

1. **Tracking** — a marker indexed in frame f − 1 is predicted in frame f at its previous
   position plus the block's rigid step; the displacement of a marker changes little between
   frames, so the nearest dot within 0.3 pitch of the prediction carries its index.
2. **Propagation through neighbour links** — a dot that is not tracked (it entered the field,
   or was missed) takes the index implied by an indexed neighbour, assuming the two share
   their displacement; neighbours one pitch apart differ by the strain times the pitch, well
   under half a pitch.  Indices are accepted only when the neighbours agree.
3. **Seeding** — in the first frame (or when tracking is lost) the dots closest to their rigid
   lattice sites (residual < 0.15 pitch) seed the propagation, best first.  A periodic lattice
   makes this ambiguous for a dot displaced by more than 0.85 pitch (it looks undisplaced
   from the next site), so a frame indexed without tracking must stay below that; a stack
   that begins before friction has built up, as recorded experiments do, is tracked instead.
   Where strains are large (a neighbour's displacement differs by more than 0.3 pitch), a dot
   left over is indexed from the affine displacement field of its indexed neighbours.
4. **Consistency** — each index is used at most once per frame, and a dot whose displacement
   differs from the median of its indexed neighbours by more than 0.35 pitch is un-indexed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import interpolate
from scipy.spatial import QhullError, cKDTree

from pipeline.errors import InputError

TRACK_RADIUS = 0.3  # pitches
SEED_RADIUS = 0.15  # pitches: only clearly undisplaced dots seed
LINK_TOLERANCE = 0.3  # pitches
CONSISTENCY = 0.35  # pitches
# A frame shows the marker lattice when at least this share of its dots index validly on the
# reference lattice and they number at least this share of the reference's dots.  The shipped
# samples index 0.91–1.0 of their dots (hard_low_snr the least); a frame of noise or of
# false dots indexes a few by chance (a dot within 0.15 pitch of a site: ~7 % of the area).
LATTICE_FOUND = 0.5


@dataclass(frozen=True)
class LatticeFit:
    """Affine square lattice fitted on the reference image (pixel coordinates).

    Site (i, j) lies at ``origin_px + A @ (i, j)``; A's columns are the lattice vectors.

    Attributes
    ----------
    origin_px
        Position of site (0, 0), px.
    vectors_px
        2 × 2 matrix A, px.
    i, j
        Index of each reference dot.
    xy_px
        Measured reference positions (N, 2), px.
    sigma_px
        Their localisation uncertainty, px.
    residual_px
        RMS distance of the dots from their fitted sites, px.
    use_measured
        Reference positions are the measured dots (the lattice has irregularities beyond the
        localisation noise), or the fitted sites (it is regular within the noise, and the fit
        over all dots is far more precise than any one dot).
    """

    origin_px: NDArray[np.float64]
    vectors_px: NDArray[np.float64]
    i: NDArray[np.int64]
    j: NDArray[np.int64]
    xy_px: NDArray[np.float64]
    sigma_px: NDArray[np.float64]
    residual_px: float
    use_measured: bool = True

    @property
    def pitch_px(self) -> float:
        """Mean length of the two lattice vectors, px."""
        return float(np.mean(np.linalg.norm(self.vectors_px, axis=0)))

    @property
    def angle_rad(self) -> float:
        """Orientation of the first lattice vector from +x, rad."""
        return float(math.atan2(self.vectors_px[1, 0], self.vectors_px[0, 0]))

    @property
    def irregularity_px(self) -> float:
        """The dots' scatter about their fitted sites beyond their localisation noise, per
        axis, px: how far a marker the reference did not see may sit from its site."""
        noise2 = float(np.mean(self.sigma_px**2)) if self.sigma_px.size else 0.0
        return math.sqrt(max(0.5 * self.residual_px**2 - noise2, 0.0))

    def sites(self, i: NDArray, j: NDArray) -> NDArray[np.float64]:
        """Fitted (affine) positions of sites (i, j), shape (N, 2), px."""
        return self.origin_px + np.stack([i, j], axis=-1) @ self.vectors_px.T

    def nearest_site(self, xy: NDArray) -> tuple[NDArray, NDArray]:
        """Index (i, j) of the site nearest to each position (N, 2)."""
        ij = np.linalg.solve(self.vectors_px, (np.asarray(xy) - self.origin_px).T).T
        r = np.rint(ij).astype(np.int64)
        return r[:, 0], r[:, 1]

    def lookup(self, i: NDArray, j: NDArray) -> NDArray[np.int64]:
        """Row of each site (i, j) among the reference dots, −1 where the reference lacks it."""
        keys = site_key(self.i, self.j)
        order = np.argsort(keys)
        sk = keys[order]
        q = site_key(np.asarray(i), np.asarray(j))
        pos = np.clip(np.searchsorted(sk, q), 0, max(len(sk) - 1, 0))
        found = (len(sk) > 0) & (sk[pos] == q) if len(sk) else np.zeros(q.shape, bool)
        return np.where(found, order[pos], -1)

    def reference_positions(self, i: NDArray, j: NDArray) -> NDArray[np.float64]:
        """Reference position of each site: measured where the reference saw it and the
        lattice is irregular (``use_measured``), else the fitted site."""
        out = self.sites(i, j)
        if not self.use_measured:
            return out
        row = self.lookup(i, j)
        seen = row >= 0
        out[seen] = self.xy_px[row[seen]]
        return out


def site_key(i: NDArray, j: NDArray) -> NDArray[np.int64]:
    """One integer per lattice site (i, j), for sorting and look-ups (|i|, |j| < 2²⁰)."""
    return (np.asarray(i, np.int64) + 2**20) * 2**21 + (np.asarray(j, np.int64) + 2**20)


def fit_lattice(xy_px: NDArray, sigma_px: NDArray | None = None, source: str = "reference",
                expected_pitch_px: float | None = None) -> LatticeFit:
    """Fit pitch, orientation and origin of a square lattice to dot positions.

    Parameters
    ----------
    xy_px
        Dot positions (N, 2), px, of an unloaded image.
    sigma_px
        Their uncertainties, px (default zeros).
    source
        Named in errors.
    expected_pitch_px
        Pitch from the scene, px; checked against the fit when given.

    Raises
    ------
    InputError
        Too few dots, or dots that do not form a square lattice.
    """
    xy = np.asarray(xy_px, float)
    if sigma_px is None:
        sigma_px = np.zeros(len(xy))
    if len(xy) < 9:
        raise InputError(f"{source}: {len(xy)} dots found; a lattice fit needs at least 9")
    tree = cKDTree(xy)
    d, nb = tree.query(xy, k=5)
    nn = np.median(d[:, 1])
    vec = xy[nb[:, 1:]] - xy[:, None, :]
    ln = np.linalg.norm(vec, axis=2)
    sel = (ln > 0.7 * nn) & (ln < 1.3 * nn)
    ang = np.arctan2(vec[..., 1], vec[..., 0])[sel]
    theta = np.angle(np.mean(np.exp(4j * ang))) / 4.0  # fold the four directions
    pitch = float(np.median(ln[sel]))
    if expected_pitch_px is not None and abs(pitch / expected_pitch_px - 1) > 0.2:
        raise InputError(f"{source}: dots are {pitch:.1f} px apart, the scene's pitch is "
                         f"{expected_pitch_px:.1f} px (check pitch_m and pixel_size_m)")
    c, s = math.cos(theta), math.sin(theta)
    A = pitch * np.array([[c, -s], [s, c]])
    centre = xy[np.argmin(np.linalg.norm(xy - xy.mean(axis=0), axis=1))]
    origin = centre.copy()
    for _ in range(3):  # round to sites, refit the affine map, repeat
        ij = np.rint(np.linalg.solve(A, (xy - origin).T).T)
        M = np.column_stack([np.ones(len(xy)), ij])
        coef, *_ = np.linalg.lstsq(M, xy, rcond=None)
        origin, A = coef[0], coef[1:].T
    ij = np.rint(np.linalg.solve(A, (xy - origin).T).T).astype(np.int64)
    resid = np.linalg.norm(xy - (origin + ij @ A.T), axis=1)
    pitch = float(np.mean(np.linalg.norm(A, axis=0)))
    on_site = resid < 0.2 * pitch
    # sites claimed twice by dots on site: a spot off the site (dust on the rubber near a
    # marker) rounds to it too, but is no second marker
    _, counts = np.unique(ij[on_site], axis=0, return_counts=True)
    duplicates = int((counts > 1).sum())
    if on_site.mean() < 0.8 or duplicates > 0.05 * len(xy):
        raise InputError(
            f"{source}: the dots do not form a square lattice ({100 * on_site.mean():.0f} % "
            f"within 0.2 pitch of a site, {duplicates} sites claimed twice); expected an "
            "unloaded image of the marker network")
    # robust cut: a dot far from its site (dust, a bad fit) must not define a reference
    scale = 1.4826 * np.median(resid[on_site])
    keep = on_site & (resid < max(5.0 * scale, 0.05 * pitch))
    # a site claimed twice by kept dots keeps neither
    _, inv, counts = np.unique(ij[keep], axis=0, return_inverse=True, return_counts=True)
    keep[np.flatnonzero(keep)[counts[inv.ravel()] > 1]] = False
    # refit on the kept dots only, then test regularity: residuals against the dots' own
    # localisation errors (χ²/dof ≲ 2 means the lattice is regular within the noise)
    M = np.column_stack([np.ones(keep.sum()), ij[keep]])
    coef, *_ = np.linalg.lstsq(M, xy[keep], rcond=None)
    origin, A = coef[0], coef[1:].T
    sig = np.asarray(sigma_px, float)[keep]
    r = xy[keep] - (origin + ij[keep] @ A.T)
    chi2 = float(np.mean((r**2).sum(axis=1) / np.maximum(2 * sig**2, 1e-12))) if \
        np.all(sig > 0) else np.inf
    return LatticeFit(origin_px=np.asarray(origin), vectors_px=np.asarray(A),
                      i=ij[keep, 0], j=ij[keep, 1], xy_px=xy[keep], sigma_px=sig,
                      residual_px=float(np.sqrt(np.mean((r**2).sum(axis=1)))),
                      use_measured=not chi2 < 2.0)


@dataclass(frozen=True)
class FrameIndex:
    """Indices of the dots of one frame; ``i``, ``j`` are meaningful where ``indexed``."""

    i: NDArray[np.int64]
    j: NDArray[np.int64]
    indexed: NDArray[np.bool_]
    tracked: int
    propagated: int
    seeded: int
    unindexed: int
    inconsistent: int


_FREE = np.int64(-(2**62))  # sentinel: dot not indexed yet


def index_frame(lat: LatticeFit, xy: NDArray, shift_px: NDArray,
                previous: dict[tuple[int, int], NDArray] | None,
                step_px: NDArray, seed_from_px: NDArray | None = None) -> FrameIndex:
    """Index the dots of one frame.

    Parameters
    ----------
    lat
        The reference lattice.
    xy
        Dot positions (N, 2) in this frame, px.
    shift_px
        Rigid translation of the block since the reference image, px (2,).
    previous
        Positions of the dots indexed in the previous frame, keyed by (i, j); ``None`` to seed.
    step_px
        Rigid translation between the previous frame and this one, px (2,).
    seed_from_px
        Where the displacement is largest (the lens apex in the image), px (2,): seeds are
        taken from the half of the dots farthest from it.  A camera that starts after the
        sliding films its first frame already displaced by up to a pitch at the contact, where
        the nearest rigid site is the wrong one; far from the contact the displacement is
        small and smooth, and propagation carries the index inwards.  ``None``: any dot.
    """
    xy = np.asarray(xy, float).reshape(-1, 2)
    n = len(xy)
    ii = np.full(n, _FREE)
    ignored = ~np.isfinite(xy).all(axis=1)  # dots ruled out beforehand (static dust)
    if ignored.any():
        xy = np.where(ignored[:, None], 1e12, xy)  # far from every site and every dot
    jj = np.full(n, _FREE)
    pitch = lat.pitch_px
    taken: set[tuple[int, int]] = set()
    tracked = seeded = 0
    if n == 0:
        return FrameIndex(i=ii + 0, j=jj + 0, indexed=np.zeros(0, bool), tracked=0,
                          propagated=0, seeded=0, unindexed=0, inconsistent=0)
    tree = cKDTree(xy)

    def assign(k: int, key: tuple[int, int]) -> bool:
        if key in taken or ii[k] != _FREE:
            return False
        ii[k], jj[k] = key
        taken.add(key)
        return True

    if previous:
        keys = list(previous)
        pred = _predict(lat, keys, np.array([previous[k] for k in keys]), shift_px, step_px)
        d, nearest = tree.query(pred, k=1)
        for o in np.argsort(d):
            if d[o] >= TRACK_RADIUS * pitch:
                break
            tracked += assign(int(nearest[o]), keys[o])

    propagated = _propagate(lat, xy, ii, jj, shift_px, taken)
    if not taken:
        # seed: dots near their rigid sites, best first, among the dots far from the contact,
        # after removing the far field's common displacement (the Cerruti field still reaches
        # ~100 µm at the edge of the image while friction builds up)
        usable = ~ignored
        if seed_from_px is not None and usable.sum() >= 8:
            dist = np.linalg.norm(xy - np.asarray(seed_from_px, float), axis=1)
            usable &= dist >= np.median(dist[usable])
        si, sj = lat.nearest_site(xy - shift_px)
        rv = xy - (lat.sites(si, sj) + shift_px)
        common = np.median(rv[usable], axis=0) if usable.any() else np.zeros(2)
        si, sj = lat.nearest_site(xy - shift_px - common)
        resid = np.linalg.norm(xy - (lat.sites(si, sj) + shift_px + common), axis=1)
        resid[~usable] = np.inf
        for k in np.argsort(resid):
            if resid[k] >= SEED_RADIUS * pitch:
                break
            seeded += assign(int(k), (int(si[k]), int(sj[k])))
        propagated += _propagate(lat, xy, ii, jj, shift_px, taken)

    inconsistent = _drop_inconsistent(lat, xy, ii, jj, shift_px, tree)
    ok = (ii != _FREE) & ~ignored
    ii[~ok] = 0
    jj[~ok] = 0
    return FrameIndex(i=ii, j=jj, indexed=ok, tracked=tracked, propagated=propagated,
                      seeded=seeded,
                      unindexed=int((~ok).sum()), inconsistent=inconsistent)


def _predict(lat: LatticeFit, keys: list[tuple[int, int]], prev_xy: NDArray, shift_px: NDArray,
             step_px: NDArray) -> NDArray:
    """Where each marker of the previous frame should be now.

    The marker moves rigidly by the step, and its displacement becomes the one the previous
    frame had at its new reference position (the field is nearly stationary in the lens
    frame), interpolated linearly between the previous frame's markers.
    """
    ii = np.array([k[0] for k in keys])
    jj = np.array([k[1] for k in keys])
    ref = lat.reference_positions(ii, jj)
    x_prev = ref + (shift_px - step_px)
    u_prev = prev_xy - x_prev
    x_new = ref + shift_px
    u_new = u_prev.copy()
    if len(keys) >= 4:
        try:
            u_int = interpolate.LinearNDInterpolator(x_prev, u_prev)(x_new)
        except QhullError:  # degenerate (collinear) layout: keep the rigid prediction
            u_int = np.full_like(u_new, np.nan)
        ok = np.isfinite(u_int).all(axis=1)
        u_new[ok] = u_int[ok]
    return x_new + u_new


def _propagate(lat: LatticeFit, xy: NDArray, ii: NDArray, jj: NDArray, shift_px: NDArray,
               taken: set[tuple[int, int]]) -> int:
    """Index free dots from indexed neighbours, one ring per sweep, unanimous votes only."""
    pitch = lat.pitch_px
    count = 0
    while True:
        done = np.flatnonzero(ii != _FREE)
        free = np.flatnonzero(ii == _FREE)
        if done.size == 0 or free.size == 0:
            return count
        u = xy[done] - (lat.reference_positions(ii[done], jj[done]) + shift_px)
        nbrs = cKDTree(xy[done]).query_ball_point(xy[free], 1.6 * pitch)
        lens = np.fromiter((len(b) for b in nbrs), int, len(nbrs))
        if lens.sum() == 0:
            return count
        k = np.repeat(free, lens)  # (pairs,) free dot of each pair
        m = np.concatenate([np.asarray(b, int) for b in nbrs if b])  # its indexed neighbour
        guess = xy[k] - u[m] - shift_px  # where the free dot's site would be, undisplaced
        si, sj = lat.nearest_site(guess)
        miss = np.linalg.norm(lat.sites(si, sj) - guess, axis=1)
        valid = miss < LINK_TOLERANCE * pitch
        k, si, sj = k[valid], si[valid], sj[valid]
        if k.size == 0:
            return count
        order = np.argsort(k, kind="stable")
        k, si, sj = k[order], si[order], sj[order]
        starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
        stops = np.r_[starts[1:], k.size]
        new = 0
        claimed: dict[tuple[int, int], int] = {}
        for a, b in zip(starts, stops, strict=True):
            if (si[a:b] == si[a]).all() and (sj[a:b] == sj[a]).all():
                key = (int(si[a]), int(sj[a]))
                if key not in taken:
                    claimed[key] = -1 if key in claimed else int(k[a])
        for key, dot in claimed.items():
            if dot >= 0:
                ii[dot], jj[dot] = key
                taken.add(key)
                new += 1
        if new == 0:
            new = _propagate_affine(lat, xy, ii, jj, shift_px, taken)
            if new == 0:
                return count
        count += new


def _propagate_affine(lat: LatticeFit, xy: NDArray, ii: NDArray, jj: NDArray,
                      shift_px: NDArray, taken: set[tuple[int, int]]) -> int:
    """Index free dots from the displacement field of their indexed neighbours within 2.2
    pitch: affine with 3–8 neighbours, quadratic with 9 or more."""
    pitch = lat.pitch_px
    done = np.flatnonzero(ii != _FREE)
    free = np.flatnonzero(ii == _FREE)
    if done.size < 3 or free.size == 0:
        return 0
    u = xy[done] - (lat.reference_positions(ii[done], jj[done]) + shift_px)
    tree = cKDTree(xy[done])
    claimed: dict[tuple[int, int], int] = {}
    for k, nbs in zip(free, tree.query_ball_point(xy[free], 2.2 * pitch), strict=True):
        if len(nbs) < 3:
            continue
        d = (xy[done[nbs]] - xy[k]) / pitch
        M = np.column_stack([np.ones(len(nbs)), d])
        if len(nbs) >= 9:  # enough neighbours to follow the field's curvature too
            M = np.column_stack([M, d[:, 0] ** 2, d[:, 0] * d[:, 1], d[:, 1] ** 2])
        if np.linalg.matrix_rank(M) < M.shape[1]:
            continue
        coef, *_ = np.linalg.lstsq(M, u[nbs], rcond=None)
        guess = xy[k] - coef[0] - shift_px
        si, sj = lat.nearest_site(guess[None])
        if np.linalg.norm(lat.sites(si, sj)[0] - guess) < LINK_TOLERANCE * pitch:
            key = (int(si[0]), int(sj[0]))
            if key not in taken:
                claimed[key] = -1 if key in claimed else int(k)
    new = 0
    for key, dot in claimed.items():
        if dot >= 0:
            ii[dot], jj[dot] = key
            taken.add(key)
            new += 1
    return new


def _drop_inconsistent(lat: LatticeFit, xy: NDArray, ii: NDArray, jj: NDArray,
                       shift_px: NDArray, tree: cKDTree) -> int:
    """Un-index dots whose displacement disagrees with the affine field of their neighbours.

    The displacement of the indexed neighbours within 1.6 pitch (the first two rings) is
    fitted with u(x) = u0 + G (x − x_k); a dot more than 0.1 pitch (plus three times the fit's
    own residual, which grows where the field curves, near the contact edge) from that
    prediction is a dust spot or a mis-indexed dot.
    """
    ok = np.flatnonzero(ii != _FREE)
    if ok.size < 4:
        return 0
    pitch = lat.pitch_px
    u = xy[ok] - (lat.reference_positions(ii[ok], jj[ok]) + shift_px)
    P = xy[ok]
    k = min(13, ok.size)
    dist, nb = cKDTree(P).query(P, k=k, distance_upper_bound=1.6 * pitch)
    valid = np.isfinite(dist) & (nb != np.arange(ok.size)[:, None])  # not itself
    nb = np.where(valid, nb, 0)
    w = valid.astype(float)
    m = w.sum(axis=1)
    dx = (P[nb, 0] - P[:, None, 0]) / pitch
    dy = (P[nb, 1] - P[:, None, 1]) / pitch
    # batched affine fits u = c0 + c1 dx + c2 dy through each dot's neighbours (normal eqs.)
    S = lambda a: (w * a).sum(axis=1)  # noqa: E731
    A = np.stack([np.stack([S(1.0), S(dx), S(dy)], -1),
                  np.stack([S(dx), S(dx * dx), S(dx * dy)], -1),
                  np.stack([S(dy), S(dx * dy), S(dy * dy)], -1)], -2)
    affine = (m >= 4) & (np.abs(np.linalg.det(A)) > 1e-6)
    pred = np.full((ok.size, 2), np.nan)
    slack = np.zeros(ok.size)
    for c in range(2):
        v = u[nb, c]
        b = np.stack([S(v), S(v * dx), S(v * dy)], -1)
        coef = np.zeros((ok.size, 3))
        if affine.any():
            coef[affine] = np.linalg.solve(A[affine], b[affine][..., None])[..., 0]
        pred[affine, c] = coef[affine, 0]
        r = v - (coef[:, :1] + coef[:, 1:2] * dx + coef[:, 2:3] * dy)
        # curvature of the field shows in the fit's own residual (needs > 4 neighbours)
        slack += np.where(affine & (m > 4), (w * r * r).sum(axis=1) / np.maximum(m - 3, 1), 0.0)
    few = ~affine & (m >= 2)  # 2–3 neighbours: their median displacement
    for q in np.flatnonzero(few):
        pred[q] = np.median(u[nb[q][valid[q]]], axis=0)
    slack = 3.0 * np.sqrt(slack / 2.0)
    miss = np.linalg.norm(u - pred, axis=1)
    bad = ok[np.isfinite(miss) & (miss > 0.1 * pitch + slack)]
    ii[bad] = _FREE
    jj[bad] = _FREE
    return int(bad.size)


@dataclass(frozen=True)
class StackIndex:
    """Indices of every dot of a stack.

    ``valid`` marks dots that are indexed *and* belong to a track seen in at least two
    consecutive frames, a dot indexed in one frame only is not trusted.  ``static`` marks dots
    that stayed put in the image while the block moved (dust on the optics); they are never
    indexed.
    """

    frames: list[FrameIndex]
    valid: list[NDArray[np.bool_]]
    static: list[NDArray[np.bool_]]

    def summary(self) -> dict[str, int]:
        """Totals over the stack."""
        keys = ("tracked", "propagated", "seeded", "unindexed", "inconsistent")
        out = {k: int(sum(getattr(f, k) for f in self.frames)) for k in keys}
        out["static_dust"] = int(sum(s.sum() for s in self.static))
        out["dots"] = int(sum(len(f.i) for f in self.frames))
        out["valid"] = int(sum(v.sum() for v in self.valid))
        out["single_frame_dropped"] = int(sum((f.indexed & ~v).sum()
                                              for f, v in zip(self.frames, self.valid,
                                                              strict=True)))
        return out


def check_lattice_found(index: StackIndex, reference_dots: int, source: str = "stack",
                        min_fraction: float = LATTICE_FOUND) -> None:
    """Refuse a stack whose frames do not show the marker lattice (noise, a dotless image,
    false dots from compression artefacts): never a displacement field from them.

    Raises
    ------
    InputError
        ``"no marker lattice found in frame N"`` with the counts, for the first such frame
        and how many there are.
    """
    bad = []
    for f, (fi, v) in enumerate(zip(index.frames, index.valid, strict=True)):
        n, k = len(fi.i), int(v.sum())
        if n == 0 or k < min_fraction * n or k < min_fraction * reference_dots:
            bad.append((f, k, n))
    if bad:
        f, k, n = bad[0]
        raise InputError(
            f"{source}: no marker lattice found in frame {f}: {k} of its {n} dots index on "
            f"the reference lattice of {reference_dots} dots (needs {100 * min_fraction:.0f} "
            f"% of both); {len(bad)} of {len(index.frames)} frames are so.  The dots found "
            "are not the markers (noise, an empty frame, compression artefacts: raise "
            "[detection] threshold_snr) or the frames are not of this scene's block")


def static_dots(positions: list[NDArray], shifts_px: NDArray, radius_px: float = 0.75,
                min_links: int = 3) -> list[NDArray[np.bool_]]:
    """Dots that stay put in the image while the block moves: dust on the optics.

    Dots of consecutive frames within ``radius_px`` of each other, while the block moved by
    more than 4 × that, are linked; a chain of at least ``min_links`` links is static.  A
    marker in the stick zone can stand still for a frame or two during start-up; dust stays
    for the whole stack.
    """
    n = len(positions)
    links: list[tuple[NDArray, NDArray]] = [(np.zeros(0, int), np.zeros(0, int))]
    for f in range(1, n):
        a, b = positions[f - 1], positions[f]
        moved = np.linalg.norm(shifts_px[f] - shifts_px[f - 1]) > 4 * radius_px
        if len(a) == 0 or len(b) == 0 or not moved:
            links.append((np.zeros(0, int), np.zeros(0, int)))
            continue
        d, k = cKDTree(a).query(b)
        ok = d < radius_px
        links.append((np.flatnonzero(ok), k[ok]))  # dot of frame f ← dot of frame f − 1
    fwd = [np.zeros(len(p), int) for p in positions]  # links behind each dot
    for f in range(1, n):
        cur, prev = links[f]
        fwd[f][cur] = fwd[f - 1][prev] + 1
    run = [v.copy() for v in fwd]  # length of the whole chain through each dot
    for f in range(n - 1, 0, -1):
        cur, prev = links[f]
        run[f - 1][prev] = np.maximum(run[f - 1][prev], run[f][cur])
    return [r >= min_links for r in run]


def index_stack(lat: LatticeFit, positions: list[NDArray], shifts_px: NDArray,
                seed_from_px: NDArray | None = None) -> StackIndex:
    """Index the dots of every frame by tracking, propagation and seeding.

    Parameters
    ----------
    lat
        The reference lattice.
    positions
        Dot positions of each frame, (N_f, 2) px.
    shifts_px
        Rigid translation of the block in each frame since the reference image, (F, 2) px.
    seed_from_px
        The lens apex in the image, px: where a frame must be seeded afresh, seeds come from
        far from it (see :func:`index_frame`).
    """
    frames: list[FrameIndex] = []
    prev: dict[tuple[int, int], NDArray] | None = None
    static = static_dots(positions, shifts_px)
    for f, xy in enumerate(positions):
        step = shifts_px[f] - shifts_px[f - 1] if f else np.zeros(2)
        xy = np.where(static[f][:, None], np.nan, xy)  # dust fixed in the image: no marker
        fi = index_frame(lat, xy, shifts_px[f], prev, step, seed_from_px)
        frames.append(fi)
        prev = {(int(a), int(b)): xy[k] for k, (a, b, ok) in
                enumerate(zip(fi.i, fi.j, fi.indexed, strict=True)) if ok}
    keys = [set(zip(f.i[f.indexed].tolist(), f.j[f.indexed].tolist(), strict=True))
            for f in frames]
    valid = []
    for f, fi in enumerate(frames):
        before = keys[f - 1] if f else set()
        after = keys[f + 1] if f + 1 < len(frames) else set()
        v = np.array([ok and ((a, b) in before or (a, b) in after)
                      for a, b, ok in zip(fi.i.tolist(), fi.j.tolist(), fi.indexed,
                                          strict=True)], dtype=bool)
        valid.append(v)
    return StackIndex(frames=frames, valid=valid, static=static)
