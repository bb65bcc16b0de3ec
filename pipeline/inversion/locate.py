"""The contact located from the displacement field: the lens apex and the contact radius.

A lab never knows where the apex sits in the image to better than tens of µm, and a map
centred on the wrong point puts the pressure, the contact edge and the τ–p analysis in the
wrong place.  The shear ends where the contact ends, so the edge of the shear map locates it:

1. invert the field on a generous support (``search`` × the guessed radius, plus the margin)
   about the image's lens-frame origin, with the scene's prior (the smooth prior's region is
   that generous disc, so no edge is imposed where the contact is being looked for); with
   ``lens_frame_loads`` once more about the disc so found, where the material contact lies;
2. fit the map τ = −t_x over the support by a disc with a blurred edge and a gradient along
   sliding, τ = b + c (1 + g (x − x0)/a) · ½ erfc((r − a)/w), r the distance to (x0, y0),
   weighted by the map's sd (the contact-zone fit of :mod:`pipeline.imaging.contact_area`
   applied to the stress map);
3. propagate the posterior: the fitted (x0, y0, a) are linearised functionals of the map,
   δp = (Jᵀ W J)⁻¹ Jᵀ W δτ, whose covariance is the shear solve's exact functional covariance
   (:meth:`~pipeline.inversion.shear.ShearInversion.covariance`);
4. take off the estimator's own bias.  Where the field is sparse (marker tracks 20–400 µm
   apart) the map's edge is set where the tracks cross it and filled by the prior between
   them, so the fitted edge sits off the true one by an amount that depends on the pattern:
   on smooth_uniform's own field the apex came out 6 µm off in y, 15 of its sds, with the
   field itself right to 0.1 µm.  The same estimator (support, prior, λ, cells, weights) run
   on the noise-free field of the fitted disc measures that pull; a second run, on the disc
   put where the corrected estimate says, measures it where it acts, the estimate is taken
   halfway to where that run says (a damped fixed point: the pull can change sign with the
   disc's place on the tracks, and the plain iteration then alternates), and that last step
   is added to the sd as the part of the bias not known.

A uniform or graded shear ends in a step (fitted edge width ≈ the prior's ℓ); an Amontons shear
falls with the pressure to zero at the edge, so its fitted "edge" is wide and lies inside the
contact: the radius is then *not determined* by the field (``radius_determined`` false, when
w > ``sharp`` × a) and the caller keeps its Hertz or measured radius.  The centre is determined
either way (the shear is symmetric about y0 and its edge about x0).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy import optimize, special

from pipeline.errors import InputError
from pipeline.inversion.lens_frame import FittedMotion, circle
from pipeline.inversion.operators import ShearOperator, contact_support, traction_grid
from pipeline.inversion.priors import make_prior
from pipeline.inversion.shear import invert_shear

if TYPE_CHECKING:
    from pipeline.displacement import CellSamples, TrackErrors


@dataclass(frozen=True)
class ContactLocation:
    """The contact found in a displacement field (SI, the field's frame).

    Attributes
    ----------
    center_m, center_sd_m
        The apex (x0, y0) in the field's frame, the estimator's bias taken off, and its sd
        (the posterior's and the bias's unknown part), m; with ``lens_frame_loads`` where
        the lens is (X + u(X) = (x0, y0) for the apex's material point X), the sd then
        including the fitted field's error in the cells' positions X + u.
    radius_m, radius_sd_m
        The radius of the shear's edge (likewise) and its sd, m.
    radius_determined
        Whether the shear ends in an edge sharp enough to give the contact radius.
    edge_width_m
        Fitted width w of the edge, m.
    gradient
        Fitted relative gradient g of the shear along sliding over one radius.
    chi2_per_cell
        Weighted misfit of the edge model per support cell (≈ 1 or below: the model holds;
        ≫ 1: the map is not a disc of shear).
    wall_time_s
        Time of the search inversion, the fit and the bias runs, s.
    estimator_bias
        What was taken off: the bias of (x0, y0), a and g (m, m, m, −), its unknown part
        ``sd`` (m), the fit before the correction, and the disc's edge width the bias was
        measured at (m); or ``failed``, why the bias runs failed and the fit stands
        uncorrected.
    lens_frame
        With ``lens_frame_loads``: where the contact fitted in the lens frame lies in
        material coordinates — ``material_center_m`` (the centre of its edge's material
        points: the maps' origin), ``apex_material_position_m``, ``material_edge_radius_m``
        (the least and greatest distance of the edge's material points from that centre),
        ``edge_map_miss_m`` (how far the worst of them misses its lens-frame place: 0 but
        where a steep edge's folded band leaves a gap, up to two node spacings),
        ``radius_m`` (the lens-frame radius they are of: the located one where determined,
        else the guess, as the caller keeps it), ``searched_about_m`` (the centre of the
        disc searched, the contact first fitted in material coordinates);
        ``None`` when the loads act at X (the two frames are one).
    """

    center_m: tuple[float, float]
    center_sd_m: tuple[float, float]
    radius_m: float
    radius_sd_m: float
    radius_determined: bool
    edge_width_m: float
    gradient: float
    chi2_per_cell: float
    wall_time_s: float
    estimator_bias: dict | None = None
    lens_frame: dict | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def edge_visible(x_m: NDArray, y_m: NDArray, ux_m: NDArray, uy_m: NDArray,
                 radius_m: float, search: float = 1.3, sectors: int = 8) -> bool:
    """Whether the field holds data all round the contact's edge: in each of ``sectors``
    angular sectors about the origin, a few cells between ``radius_m`` and ``search`` ×
    ``radius_m`` (a field that lies inside the contact, or cuts it, cannot place its edge)."""
    X, Y = np.meshgrid(x_m, y_m)
    r = np.hypot(X, Y)
    ring = np.isfinite(ux_m) & np.isfinite(uy_m) & (r > radius_m) & (r < search * radius_m)
    sector = ((np.arctan2(Y, X) + np.pi) / (2 * np.pi) * sectors).astype(int) % sectors
    return bool(np.all(np.bincount(sector[ring], minlength=sectors) >= 3))


def _edge_model(p: NDArray, x: NDArray, y: NDArray) -> NDArray:
    x0, y0, a, w, c, g, b = p
    r = np.hypot(x - x0, y - y0)
    return b + c * (1.0 + g * (x - x0) / a) * 0.5 * special.erfc((r - a) / w)


def locate_contact(x_m: NDArray, y_m: NDArray, ux_m: NDArray, uy_m: NDArray, sigma_m: NDArray,
                   *, radius_guess_m: float, youngs_modulus_Pa: float, poisson_ratio: float,
                   thickness_m: float | None = None, factor: int = 2, margin_m: float = 100e-6,
                   prior: str = "smooth", correlation_length_m: float | None = None,
                   search: float = 1.3, sharp: float = 0.15, tol: float = 1e-3,
                   at_samples: CellSamples | None = None,
                   shared: TrackErrors | None = None,
                   lens_frame_loads: bool = False,
                   lens_normal: tuple[float, float] | None = None) -> ContactLocation:
    """Locate the contact's centre and radius from a lateral displacement field.

    Parameters
    ----------
    x_m, y_m, ux_m, uy_m, sigma_m
        The displacement field, m.
    radius_guess_m
        The radius expected (Hertz at the measured load, or the scene's), m: it sets the
        search disc (``search`` × it) and the fit's start.
    youngs_modulus_Pa, poisson_ratio, thickness_m
        The rubber (``thickness_m`` for a bonded layer).
    factor, margin_m, prior, correlation_length_m, tol
        As for :func:`~pipeline.inversion.maps.invert_displacement`.
    search
        Radius of the searched disc over the guess.
    sharp
        The largest edge width, as a fraction of the radius, that still determines it.
    at_samples
        The field stated where each cell's samples lie, fitted there (as
        :func:`~pipeline.inversion.maps.invert_displacement` does); ``None``: the centres.
    shared
        The errors markers share along their tracks, weighed as the maps' inversion does.
    lens_frame_loads
        The lens acts where the rubber is: the contact is a disc where the material points
        are now, X + u(X) (u the search's fitted field), and in material coordinates a
        distorted one (at the seed's contact its edge lies 1.44–1.52 mm from its centre for
        a = 1.46 mm, and a disc fitted there sits 50 µm off that centre).  The edge model is
        fitted at the cells' lens-frame positions, times their area stretch J_s (a uniform
        lens-frame shear is J_s τ per reference area); the bias runs put the disc there too.
        The search is run twice: about the origin, then about the disc fitted there in
        material coordinates (the material contact lies downstream of the lens by about
        the displacement under it, 0.4–0.6 mm at the seed's shears, and the first disc can
        cut it).
        ``center_m`` is then the apex where the lens is (the field's frame, the fitted
        field's absolute displacement: the data's rigid offset is not measured), and
        ``lens_frame`` says where that contact lies in material coordinates.
    lens_normal
        (lens radius, normal force) (m, N) where the lens presses along its own normal
        (``lens_normal_pressure``): the lateral part of its pressure, p ξ/R about the fitted
        apex (radially outward: read as shear it is a gradient of −0.1 and puts the apex
        3 µm off at the seed's contact), is taken off the map — the same estimator run on
        its field, by linearity — and the edge fitted again.

    Raises
    ------
    InputError
        When the map holds no disc of shear to fit (no contact in the field, or the fit does
        not converge).
    """
    t0 = time.perf_counter()
    xc, yc = traction_grid(x_m, y_m, factor)
    X, Y = np.meshgrid(xc, yc)
    a0 = radius_guess_m

    def search_about(center: tuple[float, float]):
        """The search inversion on the disc of ``search`` × the guess about ``center``."""
        region = contact_support(xc, yc, search * a0, 0.0, center)
        support = contact_support(xc, yc, search * a0, margin_m, center)
        op = ShearOperator(x_m, y_m, support, factor, youngs_modulus_Pa, poisson_ratio,
                           thickness_m,
                           offsets_m=None if at_samples is None else at_samples.offset_m)
        # zero-mean: the searched disc straddles the edge, where a plane fitted over it
        # means nothing (the maps' trend lives on the located contact)
        pr = make_prior(prior, support, region, op.traction_cell_m, correlation_length_m,
                        trend="none")
        if at_samples is None:
            sh = invert_shear(ux_m, uy_m, sigma_m, op, tol=tol, prior=pr, shared=shared)
        else:
            sh = invert_shear(at_samples.ux_m, at_samples.uy_m, at_samples.sigma_m, op,
                              tol=tol, prior=pr, centred=(ux_m, uy_m, sigma_m),
                              shared=shared)
        return op, sh, support

    op, sh, support = search_about((0.0, 0.0))
    xs, ys = X[support], Y[support]
    tau = -sh.shear_x_Pa[support]
    sd = sh.shear_x_sd_Pa[support]
    inner = np.hypot(xs, ys) < 0.5 * radius_guess_m
    level = float(np.median(tau[inner])) if inner.any() else float(np.median(tau))
    if not np.isfinite(level) or level == 0.0:
        raise InputError("the shear map holds no contact to locate")
    start = np.array([0.0, 0.0, a0, 0.05 * a0, level, 0.0, 0.0])
    p, J, misfit = _fit_edge(tau, sd, xs, ys, start, search * a0)
    positions, stretch, motion = (xs, ys), None, None
    if lens_frame_loads:
        # The material contact sits where the rubber under the lens came from, downstream
        # of it by about the (dragged-back) displacement there: 0.38 mm at smooth_uniform's
        # 0.4 MPa, 0.57 mm at rough_gradient's 0.6 MPa, whose far edge then lay at 2.05 mm,
        # past the 1.99 mm disc searched about the lens (the map's garbage at the cut put
        # the apex 21 µm off).  The search is run again about the disc fitted in material
        # coordinates (tens of µm from the material contact's centre: room enough), and
        # the edge fitted where the rubber is from there.
        searched = (float(p[0]), float(p[1]))
        del op, sh  # the first search's operator and basis go before the second's come
        op, sh, support = search_about(searched)
        xs, ys = X[support], Y[support]
        tau = -sh.shear_x_Pa[support]
        sd = sh.shear_x_sd_Pa[support]
        p, J, misfit = _fit_edge(tau, sd, xs, ys, p, search * a0)
        p, J, misfit, motion, (positions, stretch) = _lens_frame_fit(
            p, tau, sd, op, sh, support, x_m, y_m, search * a0)
    if lens_normal is not None:
        tau = tau + _lens_normal_shear(p, lens_normal, op=op, inversion=sh, grid=(xc, yc),
                                       positions=positions, stretch=stretch,
                                       radius_m=p[2] if p[3] <= sharp * p[2] else a0,
                                       youngs_modulus_Pa=youngs_modulus_Pa,
                                       poisson_ratio=poisson_ratio, thickness_m=thickness_m)
        p, J, misfit = _fit_edge(tau, sd, *positions, p, search * a0, stretch=stretch)
    # p moves with the map as δp = (JᵀJ)⁻¹ Jᵀ δτ/sd: a linear functional of τ = −t_x
    H = J.T @ J
    L = -np.linalg.solve(H, (J / sd[:, None]).T)[:3]
    if motion is None:
        cov = sh.covariance(L, rtol=1e-2)  # sds to 0.5 %
    else:
        # where the rubber is, X + u, is itself fitted: its error moves the disc with it
        Px, Py = _position_functionals(J, H, op, support)
        cov = sh.covariance(L + Px, Py, rtol=1e-2)
    sdp = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    # the regularised map's edge is where the tracks cross it, pulled by the prior between
    # them: the same estimator run on the fitted disc's own noise-free field measures that
    # pull, and it is taken off (the reported sd adds the part of it not known)
    # a sharp disc is put in with an edge half a traction cell wide: a step sampled at
    # cell centres would move by whole cells, and its bias with it
    try:
        bias, bias_sd, w_true = _estimator_bias(p, w_floor=0.5 * op.traction_cell_m, op=op,
                                                inversion=sh, positions=positions,
                                                stretch=stretch, sd=sd, bound=search * a0)
    except (InputError, RuntimeError) as exc:
        # the fit stands uncorrected, and the record says why (the report repeats it)
        record: dict = {"failed": f"the bias runs failed ({exc}): the fit is not corrected "
                                  "for the estimator's bias on the tracks"}
    else:
        sdp = np.hypot(sdp, bias_sd)
        record = {"center_m": [float(bias[0]), float(bias[1])], "radius_m": float(bias[2]),
                  "gradient": float(bias[3]), "sd": [float(v) for v in bias_sd],
                  "fitted_center_m": [float(p[0]), float(p[1])],
                  "fitted_radius_m": float(p[2]), "edge_width_true_m": w_true}
        p = p.copy()
        p[[0, 1, 2, 5]] -= bias
    a, w = float(p[2]), float(p[3])
    determined = bool(w <= sharp * a)
    # the material contact of the radius the maps will take (the guess where the edge does
    # not give one)
    lens = None
    if motion is not None:
        lens = _material_contact(motion, p[:2], a if determined else radius_guess_m)
        lens["searched_about_m"] = list(searched)
    return ContactLocation(
        center_m=(float(p[0]), float(p[1])), center_sd_m=(float(sdp[0]), float(sdp[1])),
        radius_m=a, radius_sd_m=float(sdp[2]), radius_determined=determined,
        edge_width_m=w, gradient=float(p[5]), chi2_per_cell=misfit, estimator_bias=record,
        lens_frame=lens, wall_time_s=time.perf_counter() - t0)


def _lens_frame_fit(p: NDArray, tau: NDArray, sd: NDArray, op: ShearOperator, sh,
                    support: NDArray, x_m: NDArray, y_m: NDArray, a_max: float):
    """The edge model fitted where the support's cells now are (X + u of the search's
    fitted field, times J_s), from the material fit ``p`` carried to the lens frame.

    Returns the parameters, the Jacobian and misfit as :func:`_fit_edge` does, the
    :class:`FittedMotion` and the cells' (positions, stretch)."""
    motion = FittedMotion(x_m, y_m, op.apply(
        np.stack([sh.shear_x_Pa[support], sh.shear_y_Pa[support]]), centres=True))
    X, Y = np.meshgrid(op.x_m, op.y_m)
    u_cells, js = motion.on_cells(X.shape, op.factor)
    positions = (X[support] + u_cells[0][support], Y[support] + u_cells[1][support])
    stretch = js[support]
    # started from the material disc's edge where the rubber now is
    start = p.copy()
    start[:2] += np.mean(motion.at(*circle((p[0], p[1]), p[2])), axis=1)
    start[5] = 0.0
    q, J, misfit = _fit_edge(tau, sd, *positions, start, a_max, stretch=stretch)
    return q, J, misfit, motion, (positions, stretch)


def _position_functionals(J: NDArray, H: NDArray, op: ShearOperator,
                          support: NDArray) -> tuple[NDArray, NDArray]:
    """(x0, y0, a) of the lens-frame fit as linear functionals (3 × support cells, on t_x and
    on t_y) of the fitted field's error at the cells' positions X + u.

    The model depends on a cell's position ξ through ξ − (x0, y0), so ∂r/∂ξ_c is minus the
    centre's column of the residual's Jacobian J, and δp = H⁻¹ Jᵀ (J_x0 δξ_x + J_y0 δξ_y)
    (H = JᵀJ): a shift of every cell by Δ moves the centre by Δ.  δξ_c is the cells' block
    mean of u = K t (:meth:`FittedMotion.on_cells`), so its functional on t is the operator's
    adjoint of the weights spread over each cell's nodes (the stretch's change is left out:
    second order in the centre)."""
    f = op.factor
    ny, nx = support.shape
    out = []
    for col in (0, 1):
        W = np.linalg.solve(H, (J * J[:, [col]]).T)[:3]  # (3, cells): δp per δξ_col
        cells = np.zeros((3, ny, nx))
        cells[:, support] = W
        nodes = np.zeros((3, 2, *op.shape))
        spread = np.repeat(np.repeat(cells, f, axis=1), f, axis=2) / f**2
        nodes[:, col, :ny * f, :nx * f] = spread
        out.append(np.stack([op.adjoint(nodes[k], centres=True) for k in range(3)]))
    # (3, 2, n) each: the x part weighs t_x and t_y, likewise the y part
    Lx = out[0][:, 0] + out[1][:, 0]
    Ly = out[0][:, 1] + out[1][:, 1]
    return Lx, Ly


def _lens_normal_shear(p: NDArray, lens_normal: tuple[float, float], *, op: ShearOperator,
                       inversion, grid: tuple[NDArray, NDArray],
                       positions: tuple[NDArray, NDArray], stretch: NDArray | None,
                       radius_m: float, youngs_modulus_Pa: float, poisson_ratio: float,
                       thickness_m: float | None) -> NDArray:
    """What the lateral part of the lens's pressure (p ξ/R on each support cell, J_s times
    it in the lens frame; p the lens's pressure on a contact of ``radius_m`` about the
    fitted apex p[:2]) puts into the estimator's map of τ = −t_x, Pa: to be added back."""
    from scipy import interpolate

    from pipeline.inversion.pressure import pressure_from_lens

    lens_radius_m, normal_force_N = lens_normal
    xc, yc = grid
    pmap = pressure_from_lens(xc, yc, contact_support(xc, yc, radius_m, 0.0), lens_radius_m,
                              normal_force_N, youngs_modulus_Pa, poisson_ratio,
                              thickness_m=thickness_m).pressure_Pa  # about the origin
    xi = (positions[0] - p[0], positions[1] - p[1])
    pc = interpolate.RegularGridInterpolator((yc, xc), pmap, bounds_error=False,
                                             fill_value=0.0)((xi[1], xi[0]))
    pc = pc if stretch is None else pc * stretch
    U = op.apply(np.stack([pc * xi[0], pc * xi[1]]) / lens_radius_m)
    return inversion.estimate(U[0], U[1])[0]


def _material_contact(motion: FittedMotion, apex: NDArray, radius: float) -> dict:
    """Where the lens-frame contact (``radius`` about ``apex``) lies in material
    coordinates: the apex's material point, the centre of the edge's material points and
    their distances from it (m)."""
    c = (float(apex[0]), float(apex[1]))
    edge = motion.edge(c, radius)
    miss = motion.miss_m(edge, *circle(c, radius))
    centre = edge.mean(axis=1)
    r = np.hypot(edge[0] - centre[0], edge[1] - centre[1])
    under = motion.material_points(np.array(apex[0]), np.array(apex[1]))
    return {"material_center_m": [float(centre[0]), float(centre[1])], "radius_m": radius,
            "apex_material_position_m": [float(under[0]), float(under[1])],
            "material_edge_radius_m": [float(r.min()), float(r.max())],
            "edge_map_miss_m": miss,
            "frame": "the disc fitted where the rubber is, X + u(X), u the fitted field "
                     "(absolute: the data's rigid offset is not measured)"}


def _fit_edge(tau: NDArray, sd: NDArray, xs: NDArray, ys: NDArray, start: NDArray,
              a_max: float, stretch: NDArray | None = None) -> tuple[NDArray, NDArray, float]:
    """The edge model fitted to the map τ ± sd at (xs, ys) from ``start``: the parameters,
    the Jacobian of the weighted residual in them, and the misfit per cell.  With
    ``stretch`` J_s (the lens frame: (xs, ys) where the cells now are) the model is J_s times
    the edge, the lens-frame shear per reference area.

    Raises
    ------
    InputError
        The fit did not converge.
    """
    a0, level = float(start[2]), float(start[4])
    # scaled parameters so that one unit is a comparable step in each
    scale = np.array([1e-2 * a0, 1e-2 * a0, 1e-2 * a0, 1e-2 * a0, abs(level), 1e-2,
                      abs(level)])
    lo = np.array([start[0] - 0.5 * a0, start[1] - 0.5 * a0, 0.3 * a0, 1e-3 * a0, -np.inf,
                   -2, -np.inf])
    hi = np.array([start[0] + 0.5 * a0, start[1] + 0.5 * a0, a_max, a0, np.inf, 2, np.inf])
    js = 1.0 if stretch is None else stretch
    fit = optimize.least_squares(lambda q: (js * _edge_model(q * scale, xs, ys) - tau) / sd,
                                 np.clip(start, lo, hi) / scale, bounds=(lo / scale, hi / scale))
    if not fit.success:
        raise InputError(f"the contact's edge could not be fitted in the shear map "
                         f"({fit.message})")
    return (fit.x * scale, fit.jac / scale,
            float(np.sum(fit.fun**2) / max(fit.fun.size - 7, 1)))


def _estimator_bias(p: NDArray, *, w_floor: float, op: ShearOperator, inversion,
                    positions: tuple[NDArray, NDArray], stretch: NDArray | None, sd: NDArray,
                    bound: float, runs: int = 2,
                    damping: float = 0.5) -> tuple[NDArray, NDArray, float]:
    """The location's bias, measured by running the same estimator (support, prior, λ, cells,
    weights: :meth:`~pipeline.inversion.shear.ShearInversion.estimate`) on the noise-free
    field of a disc (at the support cells' ``positions``, times ``stretch`` in the lens
    frame, as :func:`_fit_edge` models it).

    The bias depends on where the disc sits on the tracks, so it is measured on the disc
    where the corrected estimate puts it: a fixed-point iteration for q = p − bias(q) from
    the fit p, ``runs`` estimator runs, each step after the first damped by ``damping``.
    The disc's true edge width is not the fitted one (the prior blurs a step by about its
    ℓ): the first run is on a sharp disc; when the map's edge is wider than what that run
    brings back, later runs put in the fitted width less that resolution in quadrature (erfc
    edges are Gaussian-blurred steps, whose widths add so).

    Returns
    -------
    bias
        (x0, y0, a, g) as the estimator returns them less as put in: m, m, m, −.
    bias_sd
        (x0, y0, a) the part of the bias not known, m: the last (damped) step.
    w_true
        The disc's edge width the bias is measured at, m.
    """
    px, py = positions
    js = 1.0 if stretch is None else stretch

    def bias_at(q: NDArray) -> tuple[NDArray, float]:
        tx = -js * _edge_model(q, px, py)
        U = op.apply(np.stack([tx, np.zeros_like(tx)]))
        t_back = inversion.estimate(U[0], U[1])
        back, _, _ = _fit_edge(-t_back[0], sd, px, py, q, bound, stretch=stretch)
        return (back - q)[[0, 1, 2, 5]], float(back[3])

    idx = [0, 1, 2, 5]
    q = p.copy()
    q[3], q[6] = w_floor, 0.0  # a sharp disc, nothing outside it
    bias, w_back = bias_at(q)
    change = np.abs(bias[:3])
    w_true = w_floor if p[3] <= 1.1 * w_back else float(np.sqrt(p[3] ** 2 - w_back**2))
    # q ← q + ω (p − bias(q) − q) after the first step (ω = ``damping``): where the
    # estimator's pull changes sign with where the disc sits on the tracks, the plain
    # iteration (ω = 1) alternates about the fixed point — rough_gradient fitted at its
    # samples: the apex in y −2.6, −1.2, −2.0 µm over 2–4 runs, each step ~0.6 of the last
    # and of the other sign; ω = ½ takes the alternation's midpoint (two runs: −1.4 ± 1.3 µm,
    # three: −1.6 ± 0.6, the steps 1.2 and 0.26 µm; smooth_uniform's 0.39 and 0.16 µm)
    target = p[idx] - bias  # the next iterate's disc
    for _ in range(runs - 1):
        q_new = q.copy()
        q_new[idx] = target
        q_new[3] = w_true
        bias, _ = bias_at(q_new)
        q = q_new
        target = q[idx] + damping * (p[idx] - bias - q[idx])
        change = np.abs(target - q[idx])[:3]
    return p[idx] - target, change, w_true
