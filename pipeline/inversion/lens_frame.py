"""Where a fitted lateral field has carried the rubber: the lens frame of ``lens_frame_loads``.

The field and the maps are stated at the material points' reference positions X; the lens
presses and drags the rubber where it *is*, X + u(X).  A :class:`FittedMotion` holds a dense,
smooth fitted field (the shear solve's model, ``K t``, on the field's nodes: absolute, the
data's rigid offset not in it) and answers the two questions the lens frame asks of it:

- where is each traction cell now (X + u, block-averaged over the cell's nodes), and how much
  has its area grown (the surface stretch J_s = det(I + ∂u/∂X));
- which material point is now at a given place ξ (X + u(X) = ξ, a contraction since
  |∂u/∂X| < 1), e.g. the points of the contact's edge in the lens frame or the apex.

Both :func:`~pipeline.inversion.locate.locate_contact` (the contact fitted as a disc where the
rubber is) and :func:`~pipeline.inversion.maps.invert_displacement` (the friction law and the
gradient in the lens frame) read their geometry from here.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray
from scipy import interpolate

from pipeline.errors import InputError
from pipeline.friction import surface_stretch


def circle(center_m: tuple[float, float], radius_m: float,
           n: int = 72) -> tuple[NDArray, NDArray]:
    """``n`` points evenly round the circle of ``radius_m`` about ``center_m``, m."""
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return center_m[0] + radius_m * np.cos(th), center_m[1] + radius_m * np.sin(th)


@dataclass(frozen=True)
class FittedMotion:
    """A fitted lateral field u(X) on the displacement grid's nodes.

    Attributes
    ----------
    x_m, y_m
        The nodes, m.
    u_m
        (2, ny, nx) the field (u_x, u_y) there, m.
    """

    x_m: NDArray
    y_m: NDArray
    u_m: NDArray

    def on_cells(self, shape: tuple[int, int], factor: int) -> tuple[NDArray, NDArray]:
        """Each traction cell's displacement and area stretch, block-averaged over its
        ``factor`` × ``factor`` nodes.

        Returns
        -------
        u_cells
            (2, ny, nx) mean displacement of the cell's nodes, m.
        stretch
            (ny, nx) mean J_s of the cell's nodes.
        """
        ny, nx = shape
        u = self.u_m[:, :ny * factor, :nx * factor].reshape(2, ny, factor, nx, factor)
        js = surface_stretch(self.x_m, self.y_m, self.u_m[0], self.u_m[1])
        js = js[:ny * factor, :nx * factor].reshape(ny, factor, nx, factor)
        return u.mean(axis=(2, 4)), js.mean(axis=(1, 3))

    @cached_property
    def _interpolants(self) -> list[interpolate.RegularGridInterpolator]:
        """Bilinear interpolants of u_x, u_y and of their four derivatives ∂u_i/∂X_j (central
        differences on the grid), extrapolated beyond it."""
        grads = [g for c in range(2)
                 for g in reversed(np.gradient(self.u_m[c], self.y_m, self.x_m))]
        return [interpolate.RegularGridInterpolator((self.y_m, self.x_m), v,
                                                    bounds_error=False, fill_value=None)
                for v in (self.u_m[0], self.u_m[1], *grads)]

    def at(self, x_m: NDArray, y_m: NDArray) -> NDArray:
        """The field at points (x_m, y_m) (bilinear; extrapolated beyond the grid), m:
        (2, *shape)."""
        pts = (np.asarray(y_m, float), np.asarray(x_m, float))
        return np.stack([f(pts) for f in self._interpolants[:2]])

    def material_points(self, xi_m: NDArray, eta_m: NDArray, tol_m: float = 1e-9,
                        max_steps: int = 100, accept_m: float = 0.0) -> NDArray:
        """The material points now at (ξ, η): X + u(X) = (ξ, η), m: (2, *shape).

        Levenberg–Marquardt on each point's 2 × 2 system with the field's gradient (Newton's
        step where I + ∂u/∂X is well conditioned, a shorter one along the gradient where it
        is not), from X = ξ − u(ξ).  Not the plain iteration X ← ξ − u(X): it contracts only
        where |∂u/∂X| < 1, and at a steep shear's edge the rubber is stretched more than that
        (rough_gradient's 0.6–0.75 MPa at the seed's camera: the plain steps cycled 0.1 mm
        apart); nor plain Newton: there the linear field's strain is log-singular and
        det(I + ∂u/∂X) changes sign in a thin band on the grid, which Newton's path crossed.

        Where a folded band leaves a gap in the map, no point reaches (ξ, η); the closest
        is returned when it misses by at most ``accept_m``.

        Raises
        ------
        InputError
            Where no material point comes within ``accept_m`` of (ξ, η) (a field so far
            from a contact's that it maps no neighbourhood there: in the wrong units).
        """
        target = np.stack([np.asarray(xi_m, float), np.asarray(eta_m, float)])
        f = self._interpolants
        X = target - self.at(target[0], target[1])
        r = target - X - self.at(X[0], X[1])
        cost = r[0] ** 2 + r[1] ** 2
        mu = np.full(cost.shape, 1e-6)
        for _ in range(max_steps):
            if float(np.max(np.abs(r))) < tol_m:
                return X
            pts = (X[1], X[0])
            a, b, c, d = (1.0 + f[2](pts), f[3](pts), f[4](pts), 1.0 + f[5](pts))
            n00, n01, n11 = a * a + c * c, a * b + c * d, b * b + d * d
            g0, g1 = a * r[0] + c * r[1], b * r[0] + d * r[1]
            lam = mu * 0.5 * (n00 + n11)
            det = (n00 + lam) * (n11 + lam) - n01 * n01
            trial = X + np.stack([(n11 + lam) * g0 - n01 * g1,
                                  (n00 + lam) * g1 - n01 * g0]) / det
            rt = target - trial - self.at(trial[0], trial[1])
            ct = rt[0] ** 2 + rt[1] ** 2
            better = ct < cost
            X, r = np.where(better, trial, X), np.where(better, rt, r)
            cost = np.where(better, ct, cost)
            mu = np.where(better, mu * 0.1, mu * 10.0)
        if float(np.max(np.abs(r))) <= accept_m:
            return X
        raise InputError(f"lens_frame_loads: no material point reaches a lens-frame position "
                         f"within {tol_m:g} m in {max_steps} steps (residual "
                         f"{float(np.max(np.abs(r))):.3g} m): the fitted displacement field "
                         "is not one a contact makes — check the field's units and "
                         "[substrate] youngs_modulus_Pa")

    def edge(self, center_m: tuple[float, float], radius_m: float,
             n: int = 72) -> NDArray:
        """The material points of the circle of ``radius_m`` about ``center_m`` where the
        rubber is (the contact's edge in the lens frame), m: (2, n).  At a steep edge the
        linear field's log-singular strain can fold a band a node or two wide and leave
        lens-frame places no point reaches: the closest point is taken there when it misses
        by at most two node spacings (:meth:`miss_m` says by how much)."""
        return self.material_points(*circle(center_m, radius_m, n),
                                    accept_m=2.0 * float(self.x_m[1] - self.x_m[0]))

    def miss_m(self, X: NDArray, xi_m: NDArray, eta_m: NDArray) -> float:
        """The largest distance between the places material points X now are and the
        lens-frame places (ξ, η) they were sought for, m."""
        moved = X + self.at(X[0], X[1])
        return float(np.max(np.hypot(moved[0] - xi_m, moved[1] - eta_m)))
