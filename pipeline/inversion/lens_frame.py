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

import numpy as np
from numpy.typing import NDArray
from scipy import interpolate

from pipeline.errors import InputError
from pipeline.friction import surface_stretch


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

    def at(self, x_m: NDArray, y_m: NDArray) -> NDArray:
        """The field at points (x_m, y_m) (bilinear; extrapolated beyond the grid), m:
        (2, *shape)."""
        pts = (np.asarray(y_m, float), np.asarray(x_m, float))
        return np.stack([interpolate.RegularGridInterpolator(
            (self.y_m, self.x_m), self.u_m[c], bounds_error=False, fill_value=None)(pts)
            for c in range(2)])

    def material_points(self, xi_m: NDArray, eta_m: NDArray, tol_m: float = 1e-9,
                        max_steps: int = 200) -> NDArray:
        """The material points now at (ξ, η): X + u(X) = (ξ, η), by X ← (ξ, η) − u(X) (a
        contraction where |∂u/∂X| < 1), m: (2, *shape).

        Raises
        ------
        InputError
            When the iteration does not settle to ``tol_m``: a fitted field whose gradient
            folds the rubber (|∂u/∂X| ≥ 1) is no contact's — the field, not the code, is
            at fault.
        """
        target = np.stack([np.asarray(xi_m, float), np.asarray(eta_m, float)])
        X = target.copy()
        for _ in range(max_steps):
            new = target - self.at(X[0], X[1])
            step = float(np.max(np.abs(new - X)))
            X = new
            if step < tol_m:
                return X
        raise InputError(f"lens_frame_loads: the material point under a lens-frame position "
                         f"did not settle in {max_steps} steps (last step {step:.3g} m): the "
                         "fitted displacement field folds the rubber (a gradient of 1 or "
                         "more), which no contact does — check the field's units and "
                         "[substrate] youngs_modulus_Pa")

    def edge(self, center_m: tuple[float, float], radius_m: float,
             n: int = 72) -> NDArray:
        """The material points of the circle of ``radius_m`` about ``center_m`` where the
        rubber is (the contact's edge in the lens frame), m: (2, n)."""
        th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        return self.material_points(center_m[0] + radius_m * np.cos(th),
                                    center_m[1] + radius_m * np.sin(th))
