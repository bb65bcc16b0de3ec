"""Forward simulation of steady sliding: what the camera would film, with its ground truth.

The chain, each step a small function:

1. :func:`traction_field` — tractions the lens exerts on the rubber: Hertz pressure from the
   lens radius, load and modulus, and a shear stress by model (``uniform``, ``amontons``,
   ``gradient``) opposing the rubber's motion (towards +x), so ``shear_x_Pa`` < 0.  Values are
   cell averages (supersampled), so the contact edge is not staircased.
2. :func:`surface_displacement` — the surface displacement, computed *aperiodically*: exact
   cell integrals of the Boussinesq–Cerruti kernel convolved by zero-padded FFT, plus the
   smooth bonded-layer correction when the scene calls for ``finite_thickness``.  This is
   independent of the inversion's operators (no inverse crime).
3. :class:`Lattice` and :func:`marker_tracks` — the square marker lattice translates with the
   block; a marker's displacement is a function of its reference (Lagrangian) position in the
   lens frame, and its image position is reference + translation + displacement.  Friction
   builds up over ``transient_length_m`` of stage travel before steady sliding.
4. Rendering (:mod:`pipeline.imaging.render`) with only the imaging effects the scene names.
5. :func:`synthesize` writes ``stack.tif``, ``reference.tif``, ``force_log.csv``, ``truth.npz``
   and ``synth.json`` atomically.
"""

from __future__ import annotations

import functools
import math
import sys
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from scipy import interpolate, signal, special
from tqdm import tqdm

from pipeline import __version__
from pipeline.errors import InputError, InternalError
from pipeline.forcelog import COLUMNS as FORCE_LOG_COLUMNS
from pipeline.imaging.camera import CameraGeometry
from pipeline.imaging.render import SpotModel, add_noise, quantize, render_dots, render_spots
from pipeline.imaging.stack import write_tiff_stack
from pipeline.io import AtomicDir, dumps_json, npz_bytes, sha256_file
from pipeline.layout import STAGE_FILES
from pipeline.mechanics.greens import cell_kernel
from pipeline.mechanics.hertz import HertzContact, hertz_sphere
from pipeline.records import StageSummary
from pipeline.scene import Scene

if TYPE_CHECKING:
    from pipeline.budget import Estimate

OUTPUT_FILES = STAGE_FILES["synth"]  # the run folder layout names them


def rng_for(seed: int, stream: str, *index: int) -> np.random.Generator:
    """An independent, reproducible random stream per purpose (and frame)."""
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(stream.encode()),
                                                         *index]))


def _uniform_hash(seed: int, stream: str, i: NDArray, j: NDArray) -> NDArray[np.float64]:
    """Uniform [0, 1) numbers fixed per lattice site (splitmix64 of seed, stream, i, j)."""
    with np.errstate(over="ignore"):
        x = (np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15)
             ^ np.uint64(zlib.crc32(stream.encode())))
        x = x + (i.astype(np.int64).astype(np.uint64) * np.uint64(0xBF58476D1CE4E5B9))
        x = x ^ (j.astype(np.int64).astype(np.uint64) * np.uint64(0x94D049BB133111EB))
        for shift, mult in ((30, 0xBF58476D1CE4E5B9), (27, 0x94D049BB133111EB)):
            x = (x ^ (x >> np.uint64(shift))) * np.uint64(mult)
        x = x ^ (x >> np.uint64(31))
    return (x >> np.uint64(11)).astype(np.float64) / float(1 << 53)


# --- 1. tractions ---------------------------------------------------------------------------


def cell_centres(lo: float, hi: float, cell: float) -> NDArray[np.float64]:
    """Centres (i + ½)·cell of the cells of a lattice aligned on 0 that cover [lo, hi]."""
    i0, i1 = math.floor(lo / cell), math.ceil(hi / cell)
    return (np.arange(i0, i1) + 0.5) * cell


@dataclass(frozen=True)
class TractionField:
    """Cell-averaged tractions on the rubber surface, lens frame, SI.

    Attributes
    ----------
    x_m, y_m
        Cell centres, 1-D, m.
    shear_x_Pa, shear_y_Pa, pressure_Pa
        2-D, indexed [y, x], Pa.  Shear is the traction the lens exerts on the rubber.
    cell_m
        Cell side, m.
    contact
        The Hertz contact the pressure comes from.
    pressure_lateral_Pa
        (2, ny, nx) the lateral part of the lens's pressure where it presses along its own
        normal (``lens_normal_pressure``: p ξ/R, radially outward), Pa; ``None``: the
        pressure acts along −z.  Not friction: the shear maps leave it out.
    """

    x_m: NDArray[np.float64]
    y_m: NDArray[np.float64]
    shear_x_Pa: NDArray[np.float64]
    shear_y_Pa: NDArray[np.float64]
    pressure_Pa: NDArray[np.float64]
    cell_m: float
    contact: HertzContact
    pressure_lateral_Pa: NDArray[np.float64] | None = None

    @property
    def normal_force_N(self) -> float:
        """∫ p dA, N."""
        return float(self.pressure_Pa.sum() * self.cell_m**2)

    @property
    def friction_force_N(self) -> float:
        """Magnitude of ∫ t dA, N."""
        fx = self.shear_x_Pa.sum() * self.cell_m**2
        fy = self.shear_y_Pa.sum() * self.cell_m**2
        return float(math.hypot(fx, fy))


def shear_magnitude(scene: Scene, x_m: NDArray, pressure_Pa: NDArray, a_m: float) -> NDArray:
    """Shear stress magnitude τ (Pa) of the scene's shear model, zero outside the contact."""
    syn = scene.synth
    assert syn is not None
    inside = pressure_Pa > 0
    if syn.shear_model == "uniform":
        tau = np.full_like(pressure_Pa, syn.shear_stress_Pa)
    elif syn.shear_model == "amontons":
        tau = syn.friction_coefficient * pressure_Pa
    else:  # gradient along sliding, as the seed paper reports
        tau = syn.shear_stress_Pa * (1.0 + syn.shear_gradient * x_m / a_m)
    return np.where(inside, tau, 0.0)


@dataclass(frozen=True)
class Deformation:
    """The rubber surface's lateral displacement and area stretch as functions of the
    reference position, (u_x, u_y, J_s), for loads placed where the rubber is
    (``lens_frame_loads``).

    Attributes
    ----------
    ux, uy, stretch
        Interpolants of the field on its grid ((Y, X) ↦ value).
    reach_m
        The largest lateral displacement, m: how far the contact moves in material
        coordinates at most.
    """

    ux: interpolate.RectBivariateSpline
    uy: interpolate.RectBivariateSpline
    stretch: interpolate.RectBivariateSpline
    reach_m: float

    @classmethod
    def of(cls, x_m: NDArray, y_m: NDArray, u: NDArray) -> Deformation:
        """From the lateral field u (≥ 2, ny, nx) on the grid (x_m, y_m), m."""
        from pipeline.friction import surface_stretch

        J = surface_stretch(x_m, y_m, u[0], u[1])
        # the stretch linearly: at a shear's edge the strain is log-singular, and a cubic
        # would overshoot between the nodes
        return cls(ux=interpolate.RectBivariateSpline(y_m, x_m, u[0]),
                   uy=interpolate.RectBivariateSpline(y_m, x_m, u[1]),
                   stretch=interpolate.RectBivariateSpline(y_m, x_m, J, kx=1, ky=1),
                   reach_m=float(np.max(np.hypot(u[0], u[1]))))

    def on_grid(self, x_m: NDArray, y_m: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """(u_x, u_y, J_s) on the tensor grid of increasing ``x_m``, ``y_m`` ([y, x] arrays;
        a tensor-product evaluation: 18× faster than at the same points scattered)."""
        return self.ux(y_m, x_m), self.uy(y_m, x_m), self.stretch(y_m, x_m)

    def material_points(self, x: NDArray, y: NDArray, steps: int = 60
                        ) -> tuple[NDArray, NDArray]:
        """The reference positions X of the material points now at (x, y) (X + u(X) = x,
        m): X ← x − u(X) from X = x, a contraction where |∂u/∂X| < 1 (the rubber does not
        fold)."""
        X, Y = np.asarray(x, float), np.asarray(y, float)
        for _ in range(steps):
            X, Y = x - self.ux.ev(Y, X), y - self.uy.ev(Y, X)
        return X, Y

    def at(self, X: NDArray, Y: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """(u_x, u_y, J_s) at scattered reference points (X, Y) (arrays of one shape, m):
        where a finite-element mesh integrates its loads."""
        return self.ux.ev(Y, X), self.uy.ev(Y, X), self.stretch.ev(Y, X)


def traction_field(
    scene: Scene,
    cell_m: float,
    extent_m: tuple[float, float, float, float] | None = None,
    subsamples: int = 8,
    deformation: Deformation | None = None,
) -> TractionField:
    """Cell-averaged Hertz pressure and model shear on an aligned grid.

    Parameters
    ----------
    scene
        A scene with a ``[synth]`` table.
    cell_m
        Cell side, m.
    extent_m
        (x_min, x_max, y_min, y_max) to cover, m; default: the contact's bounding square
        (widened by the deformation's reach).
    subsamples
        Sub-samples per cell and axis for the cell averages.
    deformation
        Loads where the rubber is (``lens_frame_loads``): the cell at reference position X
        carries the lens-frame loads at X + u(X), times J_s(X) (per reference area);
        ``None``: at X.

    With ``lens_normal_pressure`` the pressure's lateral part p ξ/R (ξ the lens-frame
    position, R the lens radius) is averaged too (``pressure_lateral_Pa``).
    """
    sub = scene.substrate
    hz = hertz_sphere(scene.lens.normal_force_N, scene.lens.radius_m, sub.youngs_modulus_Pa,
                      sub.poisson_ratio)
    a = hz.radius_m
    reach = 0.0 if deformation is None else deformation.reach_m
    if extent_m is None:
        extent_m = (-a - reach, a + reach, -a - reach, a + reach)
    x = cell_centres(extent_m[0], extent_m[1], cell_m)
    y = cell_centres(extent_m[2], extent_m[3], cell_m)
    off = ((np.arange(subsamples) + 0.5) / subsamples - 0.5) * cell_m
    p = np.zeros((y.size, x.size))
    tau = np.zeros_like(p)
    lateral = np.zeros((2, *p.shape)) if scene.has("lens_normal_pressure") else None
    # only cells that touch the contact need sub-sampling
    near_x = np.abs(x) < a + cell_m + reach
    near_y = np.abs(y) < a + cell_m + reach
    xs = (x[near_x][:, None] + off[None, :]).ravel()  # (nx·s,)
    ys = (y[near_y][:, None] + off[None, :]).ravel()
    if xs.size and ys.size:
        X, Y = np.meshgrid(xs, ys)
        J = 1.0
        if deformation is not None:  # the lens-frame loads where each point now is
            ux, uy, J = deformation.on_grid(xs, ys)
            X, Y = X + ux, Y + uy
        P = hz.pressure(np.hypot(X, Y))
        T = shear_magnitude(scene, X, P, a) * J
        P = P * J
        ny, nx = near_y.sum(), near_x.sum()

        def cell_mean(v: NDArray) -> NDArray:
            return v.reshape(ny, subsamples, nx, subsamples).mean(axis=(1, 3))

        p[np.ix_(near_y, near_x)] = cell_mean(P)
        tau[np.ix_(near_y, near_x)] = cell_mean(T)
        if lateral is not None:  # the lens's normal at the lens-frame position (X, Y)
            for c, xi in enumerate((X, Y)):
                lateral[c][np.ix_(near_y, near_x)] = cell_mean(P * xi / scene.lens.radius_m)
    return TractionField(x_m=x, y_m=y, shear_x_Pa=-tau, shear_y_Pa=np.zeros_like(tau),
                         pressure_Pa=p, cell_m=cell_m, contact=hz, pressure_lateral_Pa=lateral)


# --- 2. displacement ------------------------------------------------------------------------


@dataclass(frozen=True)
class DisplacementGrid:
    """Surface displacement on a grid, split into the parts due to pressure and to shear.

    The split lets the start-up transient scale the shear part alone (linear elasticity).

    Attributes
    ----------
    x_m, y_m
        Grid nodes, 1-D, m.
    from_pressure, from_shear
        Shape (3, ny, nx): (u_x, u_y, u_z), m; u_z > 0 into the rubber.
    from_large_strain
        Shape (3, ny, nx), m: what finite strain adds at the full load (``large_strain``),
        else ``None``.  The start-up transient scales it with the shear (its own load
        dependence is not followed through the transient, which the displacement stage
        leaves out of the steady field).
    large_strain
        The finite-element mesh and solve behind ``from_large_strain`` (SI), else ``None``.
    finite_block
        With ``finite_block``, the meshes and the size of the free sides' correction (SI),
        which is included in ``from_pressure`` and ``from_shear`` (it is linear in each
        load); else ``None``.
    lens_frame_loads
        With ``lens_frame_loads``, the fixed point that placed the loads where the rubber is
        (steps, last change, the stretch's range), else ``None``.  Both parts are then the
        steady state's: the start-up transient scales the shear's, while the pressure's
        placement follows the steady field (frames of the start-up are not accumulated).
    """

    x_m: NDArray[np.float64]
    y_m: NDArray[np.float64]
    from_pressure: NDArray[np.float64]
    from_shear: NDArray[np.float64]
    from_large_strain: NDArray[np.float64] | None = None
    large_strain: dict[str, Any] | None = None
    finite_block: dict[str, Any] | None = None
    lens_frame_loads: dict[str, Any] | None = None

    def total(self, shear_factor: float = 1.0) -> NDArray[np.float64]:
        """u = u_pressure + shear_factor · (u_shear + u_large_strain), shape (3, ny, nx), m."""
        u = self.from_pressure + shear_factor * self.from_shear
        if self.from_large_strain is not None:
            u = u + shear_factor * self.from_large_strain
        return u

    def splines(self) -> dict[str, interpolate.RectBivariateSpline]:
        """Bicubic interpolants of the lateral components, keyed 'px', 'py', 'sx', 'sy' (and
        'lx', 'ly' with the large-strain part)."""
        out = {}
        parts = [("p", self.from_pressure), ("s", self.from_shear)]
        if self.from_large_strain is not None:
            parts.append(("l", self.from_large_strain))
        for key, field in parts:
            for c, name in ((0, "x"), (1, "y")):
                out[key + name] = interpolate.RectBivariateSpline(self.y_m, self.x_m, field[c])
        return out


def surface_displacement(
    tractions: TractionField,
    x_m: NDArray[np.float64],
    y_m: NDArray[np.float64],
    youngs_modulus_Pa: float,
    poisson_ratio: float,
    thickness_m: float | None = None,
    kernels: dict[tuple, NDArray] | None = None,
) -> DisplacementGrid:
    """Aperiodic surface displacement at grid nodes from cell tractions.

    Parameters
    ----------
    tractions
        Cell tractions; its cells must lie on the same aligned lattice as ``x_m``, ``y_m``.
    x_m, y_m
        Output nodes (cell centres of the same lattice), 1-D, m.
    youngs_modulus_Pa, poisson_ratio
        E (Pa) and ν.
    thickness_m
        Bonded layer thickness, m; ``None`` for a half-space.
    kernels
        A caller's store of the last kernel, by its offsets and rubber: a fixed point that
        calls this at every step reuses it (a layer's kernel takes ~2 s); ``None``: built
        and dropped.
    """
    d = tractions.cell_m
    xs, ys = tractions.x_m, tractions.y_m
    for name, out, src in (("x", x_m, xs), ("y", y_m, ys)):
        shift = (out[0] - src[0]) / d
        if abs(shift - round(shift)) > 1e-6 or not np.allclose(np.diff(out), d):
            raise InternalError(f"output {name} nodes are not on the traction lattice")
    # offsets observer − source covered by a 'valid' convolution, in order
    ox = (x_m[0] - xs[-1]) + d * np.arange(x_m.size + xs.size - 1)
    oy = (y_m[0] - ys[-1]) + d * np.arange(y_m.size + ys.size - 1)
    # the offsets are whole cells (checked above): they and the rubber name the kernel
    key = (int(round(ox[0] / d)), ox.size, int(round(oy[0] / d)), oy.size, d,
           youngs_modulus_Pa, poisson_ratio, thickness_m)
    K = None if kernels is None else kernels.get(key)
    if K is None:
        if kernels is not None:
            kernels.clear()  # one kernel alive at a time: the memory estimate counts one
        OX, OY = np.meshgrid(ox, oy)
        K = cell_kernel(OX, OY, d, youngs_modulus_Pa, poisson_ratio, thickness_m)
        del OX, OY
        if kernels is not None:
            kernels[key] = K

    def conv(kernel: NDArray, load: NDArray) -> NDArray:
        if not np.any(load):
            return np.zeros((y_m.size, x_m.size))
        return signal.fftconvolve(kernel, load, mode="valid")

    t = (tractions.shear_x_Pa, tractions.shear_y_Pa)
    p = tractions.pressure_Pa
    from_p = np.stack([conv(K[i, 2], p) for i in range(3)])
    if tractions.pressure_lateral_Pa is not None:  # the pressure's: it is not friction
        q = tractions.pressure_lateral_Pa
        from_p = from_p + np.stack([conv(K[i, 0], q[0]) + conv(K[i, 1], q[1])
                                    for i in range(3)])
    from_s = np.stack([conv(K[i, 0], t[0]) + conv(K[i, 1], t[1]) for i in range(3)])
    return DisplacementGrid(x_m=x_m, y_m=y_m, from_pressure=from_p, from_shear=from_s)


def analytic_loads(scene: Scene, contact: HertzContact,
                   deformation: Deformation | None = None, centre_x_m: float = 0.0
                   ) -> tuple[Callable, Callable, tuple[Callable, Callable] | None]:
    """The scene's loads as functions (X, Y) ↦ Pa of the reference position: the friction
    along x, the pressure and (``lens_normal_pressure``) the pressure's lateral part p ξ/R
    along x and y, else ``None`` — what a finite-element mesh integrates at its own
    quadrature points, so that it sees the analytic loads, not the synthesis's cells.

    With ``deformation`` (``lens_frame_loads``) the point X carries the lens-frame loads at
    ξ = X + u(X) times the area stretch J_s(X) (per reference area, as
    :func:`traction_field`); without, ξ = X.  The functions take a block's coordinates,
    centred ``centre_x_m`` (m) along x from the synthesis's origin.
    """
    a, R = contact.radius_m, scene.lens.radius_m

    def lens_frame(Xb: NDArray, Y: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """ξ, η, the lens's pressure there and J_s at the block's point (Xb, Y)."""
        X = Xb + centre_x_m
        if deformation is None:
            return X, Y, contact.pressure(np.hypot(X, Y)), np.ones(np.shape(X))
        ux, uy, J = deformation.at(X, Y)
        xi, eta = X + ux, Y + uy
        return xi, eta, contact.pressure(np.hypot(xi, eta)), J

    def shear_x(X: NDArray, Y: NDArray) -> NDArray:
        xi, _, P, J = lens_frame(X, Y)
        return -shear_magnitude(scene, xi, P, a) * J

    def pressure(X: NDArray, Y: NDArray) -> NDArray:
        _, _, P, J = lens_frame(X, Y)
        return P * J

    if not scene.has("lens_normal_pressure"):
        return shear_x, pressure, None

    def lateral_x(X: NDArray, Y: NDArray) -> NDArray:
        xi, _, P, J = lens_frame(X, Y)
        return P * xi / R * J

    def lateral_y(X: NDArray, Y: NDArray) -> NDArray:
        _, eta, P, J = lens_frame(X, Y)
        return P * eta / R * J

    return shear_x, pressure, (lateral_x, lateral_y)


def _summed(*loads: Callable | None) -> Callable | None:
    """One load (X, Y) ↦ Pa, the sum of those given (``None`` where none is)."""
    given = [f for f in loads if f is not None]
    if not given:
        return None
    return lambda X, Y: sum(f(X, Y) for f in given)


def large_strain_correction(scene: Scene, contact: HertzContact, x_m: NDArray,
                            y_m: NDArray, deformation: Deformation | None = None,
                            model=None, centre_x_m: float = 0.0
                            ) -> tuple[NDArray, dict[str, Any], Any]:
    """What finite strain adds to the linear surface displacement on the grid (x_m, y_m).

    The neo-Hookean block's surface displacement less the linear block's, both solved on one
    finite-element mesh (``[effect.large_strain]``, the synthesis's: finer than the
    inversion's) under the scene's dead tractions — the Hertz pressure, the shear model and
    (``lens_normal_pressure``) the pressure's lateral part evaluated at the quadrature
    points, so that the mesh sees the analytic loads, not the cells', and placed where the
    rubber is by ``deformation`` (``lens_frame_loads``; :func:`analytic_loads`):
    :meth:`~pipeline.mechanics.hyperelastic.LargeStrainBlock.correction_on_grid`.

    Parameters
    ----------
    model
        The block an earlier call built (its mesh and set-up kept; Newton starts from its
        last solution moved by the linear response to the change of load); ``None``: built
        here.
    centre_x_m
        Where along x the block (and its mesh, refined about the contact's edge) is centred,
        m: the material contact's centre when the loads act where the rubber is, as the
        inversion centres it.

    Returns
    -------
    (3, ny, nx) correction, m, the mesh and solve's record (SI), and the block.

    Raises
    ------
    InputError
        The grid reaches past the block, or the non-linear solve does not reach the full
        load (the fraction reached and the smallest J met are said).
    """
    from pipeline.mechanics.hyperelastic import ConvergenceError, LargeStrainBlock
    from pipeline.mechanics.layer import Block

    a = contact.radius_m
    shear_x, pressure, lateral = analytic_loads(scene, contact, deformation, centre_x_m)
    warm = model is not None
    if model is None:
        model = LargeStrainBlock(Block.of_substrate(scene.substrate),
                                 **scene.params("large_strain").mesh(a, "synth", scene.path))
    lateral_x, lateral_y = lateral or (None, None)
    try:
        delta, corr = model.correction_on_grid(
            x_m - centre_x_m, y_m, shear_x=_summed(shear_x, lateral_x), shear_y=lateral_y,
            pressure=pressure, warm=warm)
    except InputError as e:
        raise InputError(f"{scene.path}: {e}") from e
    except ConvergenceError as e:
        raise InputError(
            f"{scene.path}: large_strain: {e} (the scene's loads: [lens] normal_force_N = "
            f"{scene.lens.normal_force_N:g}, peak pressure {contact.peak_pressure_Pa:.3g} Pa, "
            f"on [substrate] youngs_modulus_Pa = {scene.substrate.youngs_modulus_Pa:g})") from e
    return delta, {**corr.to_dict(), "block_centre_x_m": centre_x_m}, model


def finite_block_correction(scene: Scene, contact: HertzContact, x_m: NDArray,
                            y_m: NDArray, deformation: Deformation | None = None,
                            model=None, centre_x_m: float = 0.0
                            ) -> tuple[NDArray, NDArray, dict[str, Any], Any]:
    """What the block's free sides add to the bonded layer's surface displacement on the grid
    (x_m, y_m): the linear finite block less the same mesh continued sideways
    (:class:`~pipeline.mechanics.finite_block.FiniteBlockCorrection`, on the synthesis's
    mesh of ``[effect.finite_block]``, finer than the inversion's), under the pressure (with
    its lateral part, ``lens_normal_pressure``) and under the shear separately (the start-up
    transient scales the shear's part alone), placed by ``deformation`` and centred at
    ``centre_x_m`` as :func:`large_strain_correction`'s.

    Returns
    -------
    (3, ny, nx) the pressure's part and the shear's, m, the meshes' record (SI) and the
    correction's model (``model``: one built by an earlier call, kept).

    Raises
    ------
    InputError
        The grid reaches past the block, or the meshes are over the memory budget.
    """
    from pipeline.mechanics.finite_block import FiniteBlockCorrection
    from pipeline.mechanics.layer import Block

    shear_x, pressure, lateral = analytic_loads(scene, contact, deformation, centre_x_m)
    lateral_x, lateral_y = lateral or (None, None)
    xb = x_m - centre_x_m  # the block's coordinates
    try:
        if model is None:
            model = FiniteBlockCorrection(
                Block.of_substrate(scene.substrate),
                **scene.params("finite_block").mesh(contact.radius_m, "synth", scene.path))
        grid = "the synthesis's grid (the camera's field and the markers' travel)"
        d_p, rp = model.correction_on_grid(xb, y_m, pressure=pressure, shear_x=lateral_x,
                                           shear_y=lateral_y, what=grid)
        d_s, rs = model.correction_on_grid(xb, y_m, shear_x=shear_x, what=grid)
    except InputError as e:
        raise InputError(f"{scene.path}: {e}") from e
    record = {**model.to_dict(), "block_centre_x_m": centre_x_m,
              "solve_s": rp.solve_s + rs.solve_s,
              "max_abs_delta_from_pressure_m": float(np.abs(d_p[:2]).max()),
              "max_abs_delta_from_shear_m": float(np.abs(d_s[:2]).max())}
    return d_p, d_s, record, model


# --- 3. kinematics --------------------------------------------------------------------------


@dataclass(frozen=True)
class Lattice:
    """Square marker lattice on the block: site (i, j) at origin + pitch · R(θ) · (i, j).

    Positions are in the lens frame at time 0 (before any translation), m.
    """

    pitch_m: float
    rotation_rad: float
    origin_m: tuple[float, float]

    def positions(self, i: NDArray, j: NDArray) -> NDArray[np.float64]:
        """Positions of sites (i, j), shape (N, 2), m."""
        c, s = math.cos(self.rotation_rad), math.sin(self.rotation_rad)
        px = self.origin_m[0] + self.pitch_m * (c * i - s * j)
        py = self.origin_m[1] + self.pitch_m * (s * i + c * j)
        return np.stack([px, py], axis=-1)

    def sites_in(self, x0: float, x1: float, y0: float, y1: float) -> tuple[NDArray, NDArray]:
        """Indices (i, j) of every site whose position lies in the box, 1-D int arrays."""
        c, s = math.cos(self.rotation_rad), math.sin(self.rotation_rad)
        corners = np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]]) - self.origin_m
        ij = corners @ np.array([[c, -s], [s, c]]) / self.pitch_m  # inverse rotation
        lo, hi = np.floor(ij.min(axis=0)) - 1, np.ceil(ij.max(axis=0)) + 1
        ii, jj = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
        ii, jj = ii.ravel().astype(int), jj.ravel().astype(int)
        pos = self.positions(ii, jj)
        keep = ((pos[:, 0] >= x0) & (pos[:, 0] <= x1) & (pos[:, 1] >= y0) & (pos[:, 1] <= y1))
        return ii[keep], jj[keep]


@dataclass(frozen=True)
class Timeline:
    """Per-frame times, stage readings, true translations and shear build-up."""

    time_s: NDArray[np.float64]
    stage_position_m: NDArray[np.float64]
    translation_m: NDArray[np.float64]  # (n, 2): true rigid translation of the block
    shear_factor: NDArray[np.float64]


def shear_buildup(stage_m: NDArray, transient_length_m: float) -> NDArray[np.float64]:
    """Fraction of the steady friction after ``stage_m`` of travel (Cattaneo–Mindlin).

    Partial slip spreads in from the contact edge until the whole contact slides after a
    travel s*: Q/Q_steady = 1 − (1 − s/s*)^{3/2} for s < s*, then 1.
    """
    x = np.clip(np.asarray(stage_m, float) / transient_length_m, 0.0, 1.0)
    return 1.0 - (1.0 - x) ** 1.5


def transient_length(scene: Scene, max_displacement_m: float) -> float:
    """The travel s* to full sliding, checked against what the rubber can physically do.

    While friction builds up, a surface point under the lens moves at most with the lens
    (stick), so the displacement cannot grow faster than the stage travels.  The build-up's
    initial slope is 1.5 u_max / s*, hence s* ≥ 1.5 u_max, the default.
    """
    s0 = scene.synth.transient_length_m
    lower = 1.5 * max_displacement_m
    if s0 is None:
        return lower
    if s0 < lower * (1 - 1e-9):
        raise InputError(
            f"{scene.path}: [synth] transient_length_m = {s0:g} m is shorter than 1.5 × the "
            f"steady displacement ({lower:.3g} m): the rubber surface would move faster "
            "than the stage during start-up; use a longer transient or omit the key")
    return s0


def timeline(scene: Scene, transient_length_m: float) -> Timeline:
    """Frame times on the force log's clock (from the first frame's time, at the camera's
    rate); the stage at v·t from the log's start; jitter when the scene names it."""
    syn = scene.synth
    assert syn is not None
    t = scene.first_frame_time_s() + np.arange(syn.n_frames) / scene.camera.frame_rate_Hz
    stage = scene.sliding.velocity_m_s * t
    trans = np.stack([stage, np.zeros_like(stage)], axis=1)
    for name in scene.effects_at("timeline"):
        trans = EFFECTS[name](scene, scene.params(name), trans)
    return Timeline(time_s=t, stage_position_m=stage, translation_m=trans,
                    shear_factor=shear_buildup(stage, transient_length_m))


@dataclass(frozen=True)
class MarkerTrack:
    """Markers of one frame (only sites that carry a marker and are seen)."""

    i: NDArray[np.int64]
    j: NDArray[np.int64]
    ref_m: NDArray[np.float64]  # (N, 2) reference position in the lens frame (Lagrangian)
    u_m: NDArray[np.float64]  # (N, 2) lateral displacement at ref_m
    xy_px: NDArray[np.float64]  # (N, 2) image position


def marker_tracks(
    scene: Scene,
    lattice: Lattice,
    cam: CameraGeometry,
    field: DisplacementGrid,
    splines: dict[str, interpolate.RectBivariateSpline] | None,
    translation_m: tuple[float, float],
    shear_factor: float,
    margin_px: float,
) -> MarkerTrack:
    """Image positions of the markers for one rigid translation of the block.

    ``splines`` are ``field.splines()`` (computed once by the caller); ``None`` gives the
    unloaded reference (no displacement).
    """
    gx0, gx1 = field.x_m[0], field.x_m[-1]
    gy0, gy1 = field.y_m[0], field.y_m[-1]
    tx, ty = translation_m
    # sites whose translated reference position lies on the displacement grid
    i, j = lattice.sites_in(gx0 - tx, gx1 - tx, gy0 - ty, gy1 - ty)
    for name in scene.effects_at("sites"):
        keep = EFFECTS[name](scene, scene.params(name), i, j)
        i, j = i[keep], j[keep]
    ref = lattice.positions(i, j)
    for name in scene.effects_at("placement"):
        ref = ref + EFFECTS[name](scene, scene.params(name), i, j)
    ref = ref + np.array([tx, ty])
    u = np.zeros_like(ref)
    if splines is not None:
        sp = splines
        Y, X = ref[:, 1], ref[:, 0]
        for c, name in ((0, "x"), (1, "y")):
            u[:, c] = sp["p" + name].ev(Y, X) + shear_factor * sp["s" + name].ev(Y, X)
            if "l" + name in sp:
                u[:, c] += shear_factor * sp["l" + name].ev(Y, X)
    xy = cam.to_px(ref + u)
    seen = ((xy[:, 0] > -margin_px) & (xy[:, 0] < cam.width_px - 1 + margin_px)
            & (xy[:, 1] > -margin_px) & (xy[:, 1] < cam.height_px - 1 + margin_px))
    return MarkerTrack(i=i[seen], j=j[seen], ref_m=ref[seen], u_m=u[seen], xy_px=xy[seen])


# --- 4. effects, by where they act ---------------------------------------------------------
#
# An imaging or measurement effect is one function here, registered under its catalogue name;
# where it acts is its catalogue entry's ``acts_on`` (pipeline/effects.py), and each place
# applies the named effects that act there, in catalogue order.  A function's signature is
# its place's: after (scene, params),
#   timeline    (translation_m (n, 2))                       → translation_m
#   sites       (i, j)                                        → mask of the sites kept
#   placement   (i, j)                                        → offsets from the sites (N, 2), m
#   background  (bg, cam, xx_px, yy_px, contact_radius_m, loaded) → bg
#   optics      (sigma_px)                                    → sigma_px
#   dots        (i, j, xy_px, time_s, cam, diameter_px, sigma_px) → (diameter_px, sigma_px)
#   moving      (cam, translation_m)       → [(xy_px, diameter_px, sigma_px, contrast), …]
#   noise       (image, rng)                                  → image
#   force_log   (normal_N, friction_N)                        → (normal_N, friction_N)

#: Effect name → the function that simulates it at its place.
EFFECTS: dict[str, Callable[..., Any]] = {}


def _effect(name: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    def register(f: Callable[..., Any]) -> Callable[..., Any]:
        EFFECTS[name] = f
        return f
    return register


@_effect("stage_jitter")
def _stage_jitter(scene: Scene, q: Any, trans: NDArray) -> NDArray:
    return trans + rng_for(scene.seed, "stage_jitter").normal(0.0, q.sd_m, trans.shape)


@_effect("missing_markers")
def _missing_markers(scene: Scene, q: Any, i: NDArray, j: NDArray) -> NDArray[np.bool_]:
    return _uniform_hash(scene.seed, "missing_markers", i, j) >= q.fraction


@_effect("marker_placement")
def _marker_placement(scene: Scene, q: Any, i: NDArray, j: NDArray) -> NDArray:
    z = [np.clip(special.ndtri(np.clip(_uniform_hash(scene.seed, f"marker_placement_{a}", i, j),
                                       1e-12, 1 - 1e-12)), -3.0, 3.0) for a in "xy"]
    return q.sd_m * np.column_stack(z)


@_effect("illumination")
def _illumination(scene: Scene, q: Any, bg: NDArray, cam: CameraGeometry, xx: NDArray,
                  yy: NDArray, contact_radius_m: float, loaded: bool) -> NDArray:
    H, W = bg.shape
    ang = math.radians(q.angle_deg)
    u = ((xx - (W - 1) / 2) * math.cos(ang) + (yy - (H - 1) / 2) * math.sin(ang)) / W
    rho2 = ((xx - (W - 1) / 2) ** 2 + (yy - (H - 1) / 2) ** 2) / (((W - 1) / 2) ** 2
                                                                  + ((H - 1) / 2) ** 2)
    bg *= (1.0 + q.gradient * u) * (1.0 - q.vignetting * rho2)
    return bg


@_effect("contact_shading")
def _contact_shading(scene: Scene, q: Any, bg: NDArray, cam: CameraGeometry, xx: NDArray,
                     yy: NDArray, contact_radius_m: float, loaded: bool) -> NDArray:
    if not loaded:  # the reference frame has no contact
        return bg
    H, W = bg.shape
    X = (xx - (W - 1) / 2) * cam.pixel_size_m + cam.center_m[0]
    Y = (yy - (H - 1) / 2) * cam.pixel_size_m + cam.center_m[1]
    bg *= 1.0 + q.contrast * _smooth_step(np.hypot(X, Y), contact_radius_m, q.edge_width_m)
    return bg


@_effect("dust")
def _dust(scene: Scene, q: Any, bg: NDArray, cam: CameraGeometry, xx: NDArray, yy: NDArray,
          contact_radius_m: float, loaded: bool) -> NDArray:
    H, W = bg.shape
    rng = rng_for(scene.seed, "dust")
    sigma = _blur_sigma(scene)
    for _ in range(q.count):
        d_px = math.exp(rng.uniform(math.log(q.min_diameter_m), math.log(q.max_diameter_m)))
        d_px /= cam.pixel_size_m
        c = q.contrast * rng.uniform(0.5, 1.0)
        pos = rng.uniform([0, 0], [W - 1, H - 1])
        bg = render_spots(bg, pos[None, :], SpotModel(d_px, sigma, c), 4)
    return bg


@_effect("lens_reflection")
def _lens_reflection(scene: Scene, q: Any, bg: NDArray, cam: CameraGeometry, xx: NDArray,
                     yy: NDArray, contact_radius_m: float, loaded: bool) -> NDArray:
    if not loaded:  # the reference is filmed without the lens
        return bg
    H, W = bg.shape
    X = (xx - (W - 1) / 2) * cam.pixel_size_m + cam.center_m[0]
    Y = (yy - (H - 1) / 2) * cam.pixel_size_m + cam.center_m[1]
    r = np.hypot(X, Y)
    bg *= 1.0 + q.contrast * np.exp(-0.5 * ((r - q.radius_m) / q.width_m) ** 2)
    return bg


@_effect("dot_size_spread")
def _dot_size_spread(scene: Scene, q: Any, i: NDArray, j: NDArray, xy_px: NDArray,
                     time_s: float, cam: CameraGeometry, diameter_px: NDArray,
                     sigma_px: NDArray) -> tuple[NDArray, NDArray]:
    u = np.clip(_uniform_hash(scene.seed, "dot_size_spread", i, j), 1e-12, 1 - 1e-12)
    z = np.clip(special.ndtri(u), -3.0, 3.0)  # one draw per marker, in every frame
    return diameter_px * (1.0 + q.relative_sd * z), sigma_px


@_effect("focus_map")
def _focus_map(scene: Scene, q: Any, i: NDArray, j: NDArray, xy_px: NDArray, time_s: float,
               cam: CameraGeometry, diameter_px: NDArray,
               sigma_px: NDArray) -> tuple[NDArray, NDArray]:
    return diameter_px, np.hypot(sigma_px, defocus_sigma_px(q, cam, xy_px, time_s))


def defocus_sigma_px(q: Any, cam: CameraGeometry, xy_px: NDArray, time_s: float) -> NDArray:
    """The ``focus_map`` effect's defocus sigma at image positions ``xy_px`` and time ``time_s``
    (the camera's clock, s), px: see :class:`pipeline.effects.FocusMap`."""
    cx, cy = (cam.width_px - 1) / 2, (cam.height_px - 1) / 2
    xy = np.asarray(xy_px, float).reshape(-1, 2)
    rho2 = ((xy[:, 0] - cx) ** 2 + (xy[:, 1] - cy) ** 2) / (cx**2 + cy**2)
    s = q.sigma_center_px + (q.sigma_corner_px - q.sigma_center_px) * rho2 \
        + q.drift_px_per_s * time_s
    return np.clip(s, 0.0, None)


@_effect("rubber_dust")
def _rubber_dust(scene: Scene, q: Any, cam: CameraGeometry,
                 translation_m: NDArray) -> list[tuple[NDArray, NDArray, NDArray, float]]:
    return [rubber_dust_spots(scene, q, cam, translation_m)]


def rubber_dust_spots(scene: Scene, q: Any, cam: CameraGeometry,
                      translation_m: NDArray) -> tuple[NDArray, NDArray, NDArray, float]:
    """The ``rubber_dust`` spots seen with the block translated by ``translation_m``:
    image positions (N, 2), diameters and blurs (N,), px, and their contrast.  The spots are
    drawn once (the scene's seed) over the stretch of block that passes the camera."""
    syn = scene.synth
    x0, x1, y0, y1 = cam.field_m()
    travel = scene.sliding.velocity_m_s * (scene.first_frame_time_s()
                                           + (syn.n_frames - 1) / scene.camera.frame_rate_Hz)
    pad = 2 * q.max_diameter_m + 20 * cam.pixel_size_m
    bx0, bx1, by0, by1 = x0 - travel - pad, x1 + pad, y0 - pad, y1 + pad
    rng = rng_for(scene.seed, "rubber_dust")
    n = int(rng.poisson(q.per_mm2 * (bx1 - bx0) * (by1 - by0) * 1e6))
    pos = rng.uniform([bx0, by0], [bx1, by1], (n, 2))
    d = np.exp(rng.uniform(math.log(q.min_diameter_m), math.log(q.max_diameter_m), n))
    xy = cam.to_px(pos + np.asarray(translation_m, float))
    sigma = math.hypot(scene.camera.psf_sigma_px, q.blur_px)
    reach = d / cam.pixel_size_m / 2 + 7 * sigma
    seen = ((xy[:, 0] > -reach) & (xy[:, 0] < cam.width_px - 1 + reach)
            & (xy[:, 1] > -reach) & (xy[:, 1] < cam.height_px - 1 + reach))
    return xy[seen], d[seen] / cam.pixel_size_m, np.full(int(seen.sum()), sigma), q.contrast


@_effect("fixed_pattern_noise")
def _fixed_pattern_noise(scene: Scene, q: Any, img: NDArray,
                         rng: np.random.Generator) -> NDArray:
    gain, offset = fixed_pattern(scene, q, img.shape)
    return img * gain + offset


def fixed_pattern(scene: Scene, q: Any, shape: tuple[int, int]) -> tuple[NDArray, NDArray]:
    """The sensor's gain and offset maps (``fixed_pattern_noise``), the same for every frame:
    a pixel reads I · gain + offset, DN.  Drawn once per sensor and kept (not per frame)."""
    return _fixed_pattern(scene.seed, q.gain_sd, q.offset_sd_DN, q.column_sd_DN, tuple(shape))


@functools.lru_cache(maxsize=2)
def _fixed_pattern(seed: int, gain_sd: float, offset_sd_DN: float, column_sd_DN: float,
                   shape: tuple[int, int]) -> tuple[NDArray, NDArray]:
    fp = rng_for(seed, "fixed_pattern_noise")  # the sensor's own stream, never a frame's
    gain = 1.0 + fp.normal(0.0, gain_sd, shape)
    offset = fp.normal(0.0, offset_sd_DN, shape) + fp.normal(0.0, column_sd_DN, shape[1])
    gain.flags.writeable = offset.flags.writeable = False  # shared between frames
    return gain, offset


@_effect("blur")
def _blur(scene: Scene, q: Any, sigma_px: float) -> float:
    return math.hypot(sigma_px, q.sigma_px)


@_effect("shot_noise")
def _shot_noise(scene: Scene, q: Any, img: NDArray, rng: np.random.Generator) -> NDArray:
    return add_noise(img, rng, 2.0**scene.camera.bit_depth - 1,
                     full_well_electrons=q.full_well_electrons)


@_effect("read_noise")
def _read_noise(scene: Scene, q: Any, img: NDArray, rng: np.random.Generator) -> NDArray:
    return add_noise(img, rng, 2.0**scene.camera.bit_depth - 1, read_noise_DN=q.sd_DN)


@_effect("force_noise")
def _force_noise(scene: Scene, q: Any, fn: NDArray, ft: NDArray) -> tuple[NDArray, NDArray]:
    rng = rng_for(scene.seed, "force_noise")
    fn = fn + rng.normal(0, q.sd_N, fn.size)
    ft = ft + rng.normal(0, q.sd_N, ft.size)
    return fn, ft



def _smooth_step(r: NDArray, edge: float, width: float) -> NDArray:
    """1 inside radius ``edge``, 0 outside, with an erf edge of ``width``."""
    return 0.5 * special.erfc((r - edge) / width)


def background_image(scene: Scene, cam: CameraGeometry, contact_radius_m: float,
                     loaded: bool) -> NDArray[np.float64]:
    """Bright background in DN with the illumination, dust and contact-shading effects named."""
    full = 2.0**scene.camera.bit_depth - 1
    H, W = cam.height_px, cam.width_px
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    bg = np.full((H, W), scene.camera.background_level * full)
    for name in scene.effects_at("background"):
        bg = EFFECTS[name](scene, scene.params(name), bg, cam, xx, yy, contact_radius_m, loaded)
    return bg


def _blur_sigma(scene: Scene) -> float:
    s = scene.camera.psf_sigma_px
    for name in scene.effects_at("optics"):
        s = EFFECTS[name](scene, scene.params(name), s)
    return s


def render_frame(scene: Scene, background: NDArray, spot: SpotModel, track: MarkerTrack,
                 stream: str, index: int, cam: CameraGeometry, time_s: float,
                 translation_m: NDArray) -> NDArray:
    """One quantised frame: the markers (each with its own size and blur where the scene's
    effects vary them) and any spots moving with the block on the background, then the noise
    effects named."""
    ss = scene.synth.supersampling
    bg = background
    for name in scene.effects_at("moving"):
        for xy, d, s, c in EFFECTS[name](scene, scene.params(name), cam, translation_m):
            bg = render_dots(bg, xy, d, s, c, ss)
    dots = scene.effects_at("dots")
    if dots:
        n = len(track.i)
        d, s = np.full(n, spot.diameter_px), np.full(n, spot.sigma_px)
        for name in dots:
            d, s = EFFECTS[name](scene, scene.params(name), track.i, track.j, track.xy_px,
                                 time_s, cam, d, s)
        img = render_dots(bg, track.xy_px, d, s, spot.contrast, ss)
    else:  # one spot model for every dot: exact, no grouping
        img = render_spots(bg, track.xy_px, spot, ss)
    noise = scene.effects_at("noise")
    if noise:
        rng = rng_for(scene.seed, stream, index)  # one stream per frame, the effects in turn
        for name in noise:
            img = EFFECTS[name](scene, scene.params(name), img, rng)
    return quantize(img, scene.camera.bit_depth)


# --- 5. the whole simulation ----------------------------------------------------------------


@dataclass(frozen=True)
class SynthResult:
    """What :func:`synthesize` wrote and its main numbers."""

    out_dir: Path
    files: dict[str, str]  # name → sha256
    summary: dict[str, Any]


def _grid_margin(scene: Scene, hz: HertzContact, tau_max_Pa: float) -> float:
    """Margin of the displacement grid beyond the camera field, m: 1.5 × the largest lateral
    displacement, at the contact centre: (1+ν)(2−ν)τa/E for uniform τ, plus the pressure's."""
    sub, a = scene.substrate, hz.radius_m
    nu, E = sub.poisson_ratio, sub.youngs_modulus_Pa
    u_est = (1 + nu) * (2 - nu) * tau_max_Pa * a / E + (1 + nu) * (1 - 2 * nu) * \
        hz.mean_pressure_Pa * a / E
    return 1.5 * u_est + 10 * scene.camera.pixel_size_m + scene.markers.diameter_m


# Bytes per point of the synthesis's largest arrays, counted from the code and checked with
# /usr/bin/time on smooth_uniform (peak 380 MB, 250 MB over the interpreter):
# sub-sampled tractions hold ~5 float arrays per sub-sample; the kernel 9 components and its
# half-space temporaries per offset, the FFT convolution 3 complex arrays per padded offset.
SUBSAMPLE_BYTES = 40
OFFSET_BYTES = 250
HANKEL_BYTES = 1500 * 8 * 5  # per wavenumber: the radial table × (kr, J0, J1, J2, product)


def memory_estimate(scene: Scene) -> Estimate:
    """Peak working memory of :func:`synthesize`, from the scene alone (nothing allocated).

    The sizes that grow with a typo: the contact's sub-sampled traction box ((2a/grid·8)²,
    a from the load, modulus and lens radius), the kernel offsets (field + margin + contact,
    per grid cell), the truth maps and, with ``finite_thickness``, the Hankel table whose
    wavenumbers scale as the field over the thickness.
    """
    from pipeline.budget import Estimate

    syn, sub, cam = scene.synth, scene.substrate, scene.camera
    assert syn is not None
    hz = hertz_sphere(scene.lens.normal_force_N, scene.lens.radius_m, sub.youngs_modulus_Pa,
                      sub.poisson_ratio)
    a = hz.radius_m
    if syn.shear_model == "amontons":
        tau = (syn.friction_coefficient or 0.0) * hz.peak_pressure_Pa
    else:
        tau = syn.shear_stress_Pa * (1 + abs(syn.shear_gradient))
    margin = _grid_margin(scene, hz, tau)
    n_t = 2 * a / syn.grid_m + 2
    fx = cam.width_px * cam.pixel_size_m + 2 * margin
    fy = cam.height_px * cam.pixel_size_m + 2 * margin
    off_x, off_y = fx / syn.grid_m + n_t, fy / syn.grid_m + n_t
    truth = (cam.width_px * cam.pixel_size_m / syn.truth_grid_m * 8) * \
        (cam.height_px * cam.pixel_size_m / syn.truth_grid_m * 8)
    parts = {"traction": (n_t * 8) ** 2 * SUBSAMPLE_BYTES,
             "kernel": off_x * off_y * OFFSET_BYTES,
             "truth": truth * SUBSAMPLE_BYTES}
    driver = (f"[lens] normal_force_N = {scene.lens.normal_force_N:g} with [substrate] "
              f"youngs_modulus_Pa = {sub.youngs_modulus_Pa:g} (contact radius {a:.3g} m) on "
              f"[synth] grid_m = {syn.grid_m:g}")
    if scene.has("finite_thickness"):
        r_max = math.hypot(off_x, off_y) * syn.grid_m / 2
        n_k = max(2001.0, 200.0 * r_max / sub.thickness_m)
        parts["hankel"] = n_k * HANKEL_BYTES
        if parts["hankel"] > max(parts.values()) / 2:
            driver = (f"[substrate] thickness_m = {sub.thickness_m:g} with finite_thickness "
                      f"(a field of {r_max:.3g} m over the layer)")
    if parts["truth"] >= max(parts.values()):
        driver = f"[synth] truth_grid_m = {syn.truth_grid_m:g}"
    if scene.has("large_strain"):
        from pipeline.mechanics.hyperelastic import memory_estimate as fe_estimate
        from pipeline.mechanics.layer import Block

        fe = fe_estimate(Block.of_substrate(sub),
                         **scene.params("large_strain").mesh(a, "synth", scene.path))
        if fe.bytes > max(parts.values()):
            driver = f"large_strain's mesh: {fe.driver}"
        parts["large_strain"] = fe.bytes
    if scene.has("finite_block"):
        from pipeline.mechanics.finite_block import memory_estimate as fb_estimate
        from pipeline.mechanics.layer import Block

        fe = fb_estimate(Block.of_substrate(sub),
                         **scene.params("finite_block").mesh(a, "synth", scene.path))
        if fe.bytes > max(parts.values()):
            driver = fe.driver
        parts["finite_block"] = fe.bytes
    if scene.has("lens_frame_loads") and "large_strain" in parts and "finite_block" in parts:
        # both blocks are kept through the rounds that place their loads
        parts["both blocks"] = parts["large_strain"] + parts["finite_block"]
    # the parts are allocated one after another: the peak is the largest (smooth_uniform:
    # 246 MB estimated, 250 MB measured)
    return Estimate("synth", max(parts.values()), driver)


def lens_frame_fixed_point(scene: Scene, field: DisplacementGrid, youngs_modulus_Pa: float,
                           poisson_ratio: float, thickness_m: float | None,
                           extra: NDArray | None = None
                           ) -> tuple[TractionField, DisplacementGrid]:
    """The loads where the rubber is: u = K t(X + u) J_s, by under-relaxed fixed-point steps
    from ``field`` (the field of the loads at X, or an earlier fixed point's).

    The map u ↦ K t(X + u) J_s oscillates where J_s is steep (the strain's log singularity at
    a shear's edge): each step goes half way (u ← (u + K t(X + u) J_s) / 2) until the rms
    change falls below ``[effect.lens_frame_loads] tolerance_m``.  ``extra`` (2, ny, nx),
    m: what the block's finite-element corrections add to the surface, held fixed: the
    rubber is then at X + u + extra, and the field returned is the linear part u.

    Raises
    ------
    InputError
        The fixed point did not settle within ``max_steps`` (a contact whose strains are
        too large for it).
    """
    q = scene.params("lens_frame_loads")
    syn = scene.synth
    xg, yg = field.x_m, field.y_m
    extra = np.zeros((2, yg.size, xg.size)) if extra is None else extra
    u = field.total()[:2] + extra
    changes: list[float] = []
    kernels: dict[tuple, NDArray] = {}  # the steps' kernel, dropped on return
    t0 = time.perf_counter()
    for _ in range(q.max_steps):
        dfm = Deformation.of(xg, yg, u)
        tr = traction_field(scene, syn.grid_m, deformation=dfm)
        new = surface_displacement(tr, xg, yg, youngs_modulus_Pa, poisson_ratio, thickness_m,
                                   kernels)
        placed = new.total()[:2] + extra
        changes.append(float(np.sqrt(np.mean((placed - u) ** 2))))
        if changes[-1] < q.tolerance_m:
            break
        u = 0.5 * (u + placed)
    else:
        raise InputError(
            f"{scene.path}: [effect.lens_frame_loads]: the loads where the rubber is did not "
            f"settle in {q.max_steps} steps (rms changes {changes[0]:.3g} → {changes[-1]:.3g} "
            f"m, tolerance_m = {q.tolerance_m:g}): raise max_steps or tolerance_m")
    a = tr.contact.radius_m
    P = tr.pressure_Pa
    cx = float((P.sum(axis=0) @ tr.x_m) / P.sum()) if P.sum() > 0 else 0.0
    X, Y = np.meshgrid(tr.x_m, tr.y_m)
    core = np.hypot(X - cx, Y) < 0.8 * a
    moved = Deformation.of(xg, yg, placed)
    Js = moved.on_grid(tr.x_m, tr.y_m)[2][core]
    # the contact's edge, a circle in the lens frame, carried back to the material points
    th = np.linspace(0.0, 2 * np.pi, 72, endpoint=False)
    edge = moved.material_points(a * np.cos(th), a * np.sin(th))
    record = {"steps": len(changes), "rms_changes_m": changes,
              "contact_centre_in_material_coordinates_m": [cx, 0.0],
              "edge_centre_in_material_coordinates_m": [float(np.mean(edge[0])), 0.0],
              "edge_material_x_range_m": [float(edge[0].min()), float(edge[0].max())],
              "stretch_range_r<0.8a": [float(Js.min()), float(Js.max())],
              "wall_time_s": time.perf_counter() - t0}
    return tr, DisplacementGrid(x_m=xg, y_m=yg, from_pressure=new.from_pressure,
                                from_shear=new.from_shear, lens_frame_loads=record)


#: The most rounds :func:`block_corrected_field` alternates the block's corrections with the
#: lens frame's placement (each a finite-element solve; three settle the seed's contact).
MAX_BLOCK_ROUNDS = 10


def _check_fine_regions(scene: Scene, contact: HertzContact, edge_x_m: tuple[float, float],
                        centre_x_m: float) -> None:
    """Refuse a block mesh whose fine region (half-width ``fine_extent_m`` about the block's
    centre ``centre_x_m``, m) does not reach the material contact's edge, whose reference
    positions span ``edge_x_m`` along x (m) where the loads act where the rubber is: an
    egg, not a disc, about its centre."""
    need = max(abs(edge_x_m[0] - centre_x_m), abs(edge_x_m[1] - centre_x_m))
    for name in ("large_strain", "finite_block"):
        if not scene.has(name):
            continue
        extent = scene.params(name).mesh(contact.radius_m, "synth", scene.path)["fine_extent_m"]
        if need > extent:
            raise InputError(
                f"{scene.path}: [effect.{name}] fine_extent_m = {extent:.4g} m does not cover "
                f"the material contact, whose edge reaches {need:.4g} m from its centre "
                f"(x = {edge_x_m[0]:.4g} … {edge_x_m[1]:.4g} m where the rubber under the lens "
                f"now is, lens_frame_loads): at least {need:.4g} m (the value is in metres)")


def block_corrected_field(scene: Scene, tr: TractionField, field: DisplacementGrid,
                          youngs_modulus_Pa: float, poisson_ratio: float,
                          thickness_m: float | None
                          ) -> tuple[TractionField, DisplacementGrid]:
    """The analytic ``field`` with the block's finite-element corrections the scene names
    (``finite_block``: the free sides, linear in each load; ``large_strain``: Δ = u_NL −
    u_lin) added.

    With ``lens_frame_loads`` the corrections move the rubber too, and so where the lens's
    loads act: the fixed point u = K t(X + u) J_s + C(t(X + u) J_s) is found by alternating
    the corrections C at the loads placed by the whole field (one warm-started solve each;
    the meshes built once in the first round, the blocks centred where the linear fixed
    point put the rubber under the contact's edge, as the inversion centres its maps) and
    the linear
    fixed point with C held (:func:`lens_frame_fixed_point`), until C changes by less than
    ``[effect.lens_frame_loads] tolerance_m`` (rms).  C is a few per cent of the field and
    depends on the placement weakly: two to three rounds.

    Raises
    ------
    InputError
        As the corrections; a fine region that misses the material contact; or the
        alternation did not settle in :data:`MAX_BLOCK_ROUNDS` rounds.
    """
    xg, yg = field.x_m, field.y_m
    lens = scene.has("lens_frame_loads")
    centre = 0.0
    if lens:
        # the blocks about the material contact (its edge's centre), as the inversion has
        # them about its maps' origin: on a block a few contacts wide the free sides'
        # correction depends on where they are
        lf = field.lens_frame_loads
        centre = lf["edge_centre_in_material_coordinates_m"][0]
        _check_fine_regions(scene, tr.contact, lf["edge_material_x_range_m"], centre)
    models: dict[str, Any] = {}  # kept between rounds (under lens_frame_loads only)
    held = np.zeros((2, yg.size, xg.size))  # the corrections' lateral part the field holds
    changes: list[float] = []
    steps: list[int] = []
    t0 = time.perf_counter()
    for _ in range(MAX_BLOCK_ROUNDS if lens else 1):
        dfm = Deformation.of(xg, yg, field.total()[:2] + held) if lens else None
        d_p = d_s = delta = None
        if scene.has("finite_block"):
            d_p, d_s, fb_record, fb_model = finite_block_correction(
                scene, tr.contact, xg, yg, deformation=dfm, model=models.get("finite_block"),
                centre_x_m=centre)
            if lens:
                models["finite_block"] = fb_model
            del fb_model
        if scene.has("large_strain"):
            delta, ls_record, ls_model = large_strain_correction(
                scene, tr.contact, xg, yg, deformation=dfm, model=models.get("large_strain"),
                centre_x_m=centre)
            if lens:
                models["large_strain"] = ls_model
            del ls_model
        new = sum(d[:2] for d in (d_p, d_s, delta) if d is not None)
        changes.append(float(np.sqrt(np.mean((new - held) ** 2))))
        held = new
        if not lens:
            break
        tr, field = lens_frame_fixed_point(scene, field, youngs_modulus_Pa, poisson_ratio,
                                           thickness_m, extra=held)
        steps.append(field.lens_frame_loads["steps"])
        if changes[-1] < scene.params("lens_frame_loads").tolerance_m:
            break
    else:
        raise InputError(
            f"{scene.path}: [effect.lens_frame_loads]: the loads where the rubber is did not "
            f"settle with the block's corrections in {MAX_BLOCK_ROUNDS} rounds (rms changes "
            f"of the corrections {changes[0]:.3g} → {changes[-1]:.3g} m, tolerance_m = "
            f"{scene.params('lens_frame_loads').tolerance_m:g}): the corrections are too "
            "steep in where the loads act for this contact; raise tolerance_m")
    lens_record = field.lens_frame_loads
    if lens:
        # the fixed point's own record is its last round's; the rounds' are these
        lens_record = {**lens_record, "block_correction_rounds": len(changes),
                       "block_correction_rms_changes_m": changes,
                       "fixed_point_steps_by_round": steps,
                       "block_rounds_wall_time_s": time.perf_counter() - t0}
    fb_rec = ls_rec = None
    if d_p is not None:
        fb_rec = fb_record
    if delta is not None:
        ls_rec = ls_record
        # against the field without it (the analytic one and the free sides')
        lateral = np.hypot(*(field.total()[:2] + held - delta[:2]))
        ls_rec["max_delta_over_max_lateral"] = float(np.hypot(delta[0], delta[1]).max()
                                                     / lateral.max())
    return tr, DisplacementGrid(
        x_m=xg, y_m=yg,
        from_pressure=field.from_pressure + (0.0 if d_p is None else d_p),
        from_shear=field.from_shear + (0.0 if d_s is None else d_s),
        from_large_strain=delta, large_strain=ls_rec, finite_block=fb_rec,
        lens_frame_loads=lens_record)


def simulate_field(scene: Scene) -> tuple[TractionField, DisplacementGrid, CameraGeometry, float]:
    """Tractions and displacement over the camera field plus a margin.

    Returns the tractions (contact box), the displacement grid, the camera and the margin (m).
    """
    syn, sub = scene.synth, scene.substrate
    assert syn is not None
    tr = traction_field(scene, syn.grid_m)
    a = tr.contact.radius_m
    if a / syn.grid_m < 20:
        raise InputError(
            f"{scene.path}: [synth] grid_m = {syn.grid_m:g} m resolves the contact radius "
            f"({a:.3g} m) with only {a / syn.grid_m:.1f} cells; use grid_m <= {a / 20:.2g}"
        )
    cam = CameraGeometry.from_scene(scene)
    nu, E = sub.poisson_ratio, sub.youngs_modulus_Pa
    tau_max = float(np.max(np.abs(tr.shear_x_Pa))) if tr.shear_x_Pa.size else 0.0
    margin = _grid_margin(scene, tr.contact, tau_max)
    x0, x1, y0, y1 = cam.field_m()
    xg = cell_centres(x0 - margin, x1 + margin, syn.grid_m)
    yg = cell_centres(y0 - margin, y1 + margin, syn.grid_m)
    thickness = sub.thickness_m if scene.has("finite_thickness") else None
    field = surface_displacement(tr, xg, yg, E, nu, thickness)
    if scene.has("lens_frame_loads"):
        tr, field = lens_frame_fixed_point(scene, field, E, nu, thickness)
    if scene.has("finite_block") or scene.has("large_strain"):
        tr, field = block_corrected_field(scene, tr, field, E, nu, thickness)
    u_max = float(np.max(np.hypot(field.total()[0], field.total()[1])))
    if u_max > margin - 5 * cam.pixel_size_m:
        named = [n for n in ("finite_block", "large_strain") if scene.has(n)]
        if named:  # the margin is the analytic layer's: the block's corrections came after
            b = scene.substrate
            raise InputError(
                f"{scene.path}: {' and '.join(named)} move the surface by up to {u_max:.3g} m, "
                f"beyond the synthesis's margin of {margin:.3g} m (set from the bonded layer's "
                f"field): the {1e3 * b.length_m:g} × {1e3 * b.width_m:g} × "
                f"{1e3 * b.thickness_m:g} mm block ([substrate] length_m, width_m, "
                "thickness_m; thickness_m defaults to the seed's 15 mm) is too slender for a "
                "contact on a layer — it bends as a column under the friction force")
        raise InternalError(f"displacement {u_max:.3g} m exceeds the grid margin {margin:.3g} m")
    return tr, field, cam, margin


def synthesize(scene: Scene, out_dir: str | Path, progress: bool | None = None,
               min_steady_frames: int = 0) -> SynthResult:
    """Simulate the scene and write its stack, reference, force log and ground truth.

    Parameters
    ----------
    scene
        A scene with a ``[synth]`` table.
    out_dir
        Destination folder; files appear there only once all are complete.
    progress
        Show a progress bar; default: only when stderr is a terminal.
    min_steady_frames
        Refuse (before anything is rendered) a recording with fewer frames of full sliding:
        the pipeline's run asks for 3, the displacement field's minimum.

    Returns
    -------
    SynthResult
    """
    if scene.synth is None:
        raise InputError(f"{scene.path}: synth needs a [synth] table in the scene")
    syn = scene.synth
    if progress is None:
        progress = sys.stderr.isatty()
    tr, field, cam, margin = simulate_field(scene)
    a = tr.contact.radius_m
    lattice = Lattice(scene.markers.pitch_m, syn.lattice_rotation_rad, syn.lattice_origin_m)
    spot = SpotModel(scene.markers.diameter_m / cam.pixel_size_m, _blur_sigma(scene),
                     scene.camera.marker_contrast)
    support = spot.support_px
    u_max = float(np.max(np.hypot(field.from_shear[0], field.from_shear[1])))
    s0 = transient_length(scene, u_max)
    tl = timeline(scene, s0)
    steady = int(np.sum(tl.shear_factor >= 1.0))
    if steady < min_steady_frames:
        fps, v = scene.camera.frame_rate_Hz, scene.sliding.velocity_m_s
        need = int(math.ceil(s0 / v * fps)) + min_steady_frames + 1
        raise InputError(
            f"{scene.path}: [synth] n_frames = {syn.n_frames} holds {steady} frames of full "
            f"sliding: the stage reaches it after {s0:.3g} m of travel ({s0 / v:.3g} s at "
            f"[sliding] velocity_m_s = {v:g}); the pipeline needs {min_steady_frames}, so "
            f"n_frames >= {need} at [camera] frame_rate_Hz = {fps:g}")
    splines = field.splines()
    bg_loaded = background_image(scene, cam, a, loaded=True)
    bg_ref = background_image(scene, cam, a, loaded=False)

    tracks: list[MarkerTrack] = []
    out_dir = Path(out_dir)
    with AtomicDir(out_dir) as tmp:

        def frames():
            for f in tqdm(range(syn.n_frames), desc="synth frames", disable=not progress,
                          file=sys.stderr):
                tk = marker_tracks(scene, lattice, cam, field, splines, tuple(tl.translation_m[f]),
                                   float(tl.shear_factor[f]), support)
                tracks.append(tk)
                yield render_frame(scene, bg_loaded, spot, tk, "frame", f, cam,
                                   float(tl.time_s[f] - tl.time_s[0]), tl.translation_m[f])

        write_tiff_stack(tmp.path("stack.tif"), frames())
        ref_track = marker_tracks(scene, lattice, cam, field, None, (0.0, 0.0), 0.0, support)
        write_tiff_stack(tmp.path("reference.tif"),
                         [render_frame(scene, bg_ref, spot, ref_track, "reference", 0, cam, 0.0,
                                       np.zeros(2))])
        _write_force_log(tmp.path("force_log.csv"), scene, tr, s0)
        truth = _truth_arrays(scene, field, tl, tracks, ref_track, tr, cam, lattice)
        with open(tmp.path("truth.npz"), "wb") as f:
            f.write(npz_bytes(truth))
        files = {n: sha256_file(tmp.path(n)) for n in OUTPUT_FILES if n != "synth.json"}
        summary = {
            "scene": scene.name,
            "pipeline_version": __version__,
            "effects": scene.resolved_effects(),
            "n_frames": syn.n_frames,
            "image_shape_px": [cam.height_px, cam.width_px],
            "contact_radius_m": a,
            "indentation_m": tr.contact.indentation_m,
            "peak_pressure_Pa": tr.contact.peak_pressure_Pa,
            "friction_force_N": tr.friction_force_N,
            "normal_force_N": tr.normal_force_N,
            "grid_m": syn.grid_m,
            "grid_margin_m": margin,
            "transient_length_m": s0,
            "steady_from_log_s": s0 / scene.sliding.velocity_m_s,
            "first_frame_time_s": scene.first_frame_time_s(),
            "max_lateral_displacement_m": float(np.max(np.hypot(field.total()[0],
                                                                field.total()[1]))),
            "markers_per_frame_mean": float(np.mean([len(t.i) for t in tracks])),
            "files": files,
        }
        if field.finite_block is not None:
            summary["finite_block"] = field.finite_block
        if field.lens_frame_loads is not None:
            summary["lens_frame_loads"] = field.lens_frame_loads
        if tr.pressure_lateral_Pa is not None:
            summary["lens_normal_pressure"] = {
                "max_lateral_traction_Pa": float(np.max(np.hypot(*tr.pressure_lateral_Pa))),
                "lens_radius_m": scene.lens.radius_m}
        if field.large_strain is not None:
            summary["large_strain"] = field.large_strain
            from pipeline.mechanics.hyperelastic import squeezed_warning

            squeezed = squeezed_warning(field.large_strain["min_J"],
                                        scene.substrate.poisson_ratio, " in the synthesis")
            if squeezed:
                summary["warnings"] = [squeezed]
        with open(tmp.path("synth.json"), "w", encoding="utf-8") as f:
            f.write(dumps_json(summary))
        files["synth.json"] = sha256_file(tmp.path("synth.json"))
    return SynthResult(out_dir=out_dir, files=files, summary=summary)


def _write_force_log(path: Path, scene: Scene, tr: TractionField, s0: float) -> None:
    syn = scene.synth
    rate = syn.force_log_rate_Hz
    t_end = scene.first_frame_time_s() + (syn.n_frames - 1) / scene.camera.frame_rate_Hz
    # the log covers the last frame (a sample at or after it)
    t = np.arange(int(math.ceil(t_end * rate - 1e-9)) + 1) / rate
    stage = scene.sliding.velocity_m_s * t
    ft = tr.friction_force_N * shear_buildup(stage, s0)
    fn = np.full_like(t, scene.lens.normal_force_N)
    for name in scene.effects_at("force_log"):
        fn, ft = EFFECTS[name](scene, scene.params(name), fn, ft)
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        f.write(",".join(FORCE_LOG_COLUMNS) + "\n")  # the reader's columns, in order
        for row in zip(t, fn, ft, stage, strict=True):
            f.write(",".join(f"{v:.9g}" for v in row) + "\n")


def _truth_arrays(scene: Scene, field: DisplacementGrid, tl: Timeline,
                  tracks: list[MarkerTrack], ref: MarkerTrack, tr: TractionField,
                  cam: CameraGeometry, lattice: Lattice) -> dict[str, NDArray]:
    syn = scene.synth
    x0, x1, y0, y1 = cam.field_m()
    u = field.total()
    # the truth's tractions are those on the material points (per reference area), as the
    # field's markers feel them: with lens_frame_loads, the lens-frame loads where each is
    dfm = Deformation.of(field.x_m, field.y_m, u) if scene.has("lens_frame_loads") else None
    truth_tr = traction_field(scene, syn.truth_grid_m, (x0, x1, y0, y1), deformation=dfm)
    X, Y = truth_tr.x_m, truth_tr.y_m
    comps = [interpolate.RectBivariateSpline(field.y_m, field.x_m, u[c])(Y, X) for c in range(3)]
    counts = np.array([len(t.i) for t in tracks])

    def cat(name: str) -> NDArray:
        return np.concatenate([getattr(t, name) for t in tracks])

    return {
        "x_m": X, "y_m": Y,
        "shear_x_Pa": truth_tr.shear_x_Pa, "shear_y_Pa": truth_tr.shear_y_Pa,
        "pressure_Pa": truth_tr.pressure_Pa,
        "ux_m": comps[0], "uy_m": comps[1], "uz_m": comps[2],
        "contact_radius_m": np.float64(tr.contact.radius_m),
        "indentation_m": np.float64(tr.contact.indentation_m),
        "normal_force_N": np.float64(tr.normal_force_N),
        "friction_force_N": np.float64(tr.friction_force_N),
        "frame_time_s": tl.time_s,
        "stage_position_m": tl.stage_position_m,
        "translation_m": tl.translation_m,
        "shear_factor": tl.shear_factor,
        "lattice_pitch_m": np.float64(lattice.pitch_m),
        "lattice_rotation_rad": np.float64(lattice.rotation_rad),
        "lattice_origin_m": np.asarray(lattice.origin_m),
        "marker_frame": np.repeat(np.arange(len(tracks)), counts),
        "marker_i": cat("i"), "marker_j": cat("j"),
        "marker_x_px": cat("xy_px")[:, 0], "marker_y_px": cat("xy_px")[:, 1],
        "marker_ref_x_m": cat("ref_m")[:, 0], "marker_ref_y_m": cat("ref_m")[:, 1],
        "marker_ux_m": cat("u_m")[:, 0], "marker_uy_m": cat("u_m")[:, 1],
        "reference_i": ref.i, "reference_j": ref.j,
        "reference_x_px": ref.xy_px[:, 0], "reference_y_px": ref.xy_px[:, 1],
        "effects": np.array(dumps_json(scene.resolved_effects())),
    }


# --- the synth stage: its adapter for pipeline.run (settings, inputs, run) ------------------------


@dataclass(frozen=True, kw_only=True)
class SynthSummary(StageSummary):
    """The synth stage's record: the recording's size and the truth's headline numbers."""

    stage: ClassVar[str] = "synth"
    n_frames: int
    contact_radius_m: float
    normal_force_N: float
    friction_force_N: float
    markers_per_frame_mean: float


SUMMARY = SynthSummary


def stage_settings(scene: Scene) -> dict[str, Any]:
    """What the synthetic recording depends on: the scene but for the analysis tables."""
    d = scene.to_dict()
    for k in ("path", "detection", "displacement", "inversion", "inputs", "material", "surface",
              "contact"):
        d.pop(k, None)
    d["scene"].pop("description", None)
    d["scene"].pop("preset", None)  # synth has no accuracy preset
    return d


def stage_inputs(scene: Scene, run_dir: Path) -> dict[str, Path]:
    """The synthesis reads no file."""
    return {}


def run_stage(scene: Scene, out: Path, inputs: dict[str, Path],
              progress: bool) -> SynthSummary:
    """Render the recording into ``out``; its summary."""
    # the displacement stage needs steady frames: say so before rendering a useless stack
    return SynthSummary.produced(
        synthesize(scene, out, progress=progress, min_steady_frames=3).summary)
