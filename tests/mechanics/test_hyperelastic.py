"""The neo-Hookean block at large strains against exact homogeneous solutions and the linear
limit."""

from __future__ import annotations

import numpy as np
import pytest

MU = 0.8e6  # PDMS: E = 2.4 MPa, ν = 0.5


def _cube(n: int = 2):
    """The unit cube (scaled to 1 mm) on Taylor–Hood bases, rollers on x = 0, y = 0, z = 0."""
    from skfem import Basis, ElementTetP1, ElementTetP2, ElementVector, MeshTet

    L = 1e-3
    t = np.linspace(0, L, n + 1)
    mesh = MeshTet.init_tensor(t, t, t)
    bu = Basis(mesh, ElementVector(ElementTetP2()), intorder=4)
    bp = Basis(mesh, ElementTetP1(), intorder=4)
    fixed = np.concatenate([bu.get_dofs(lambda x, c=c: np.isclose(x[c], 0.0)).all(f"u^{c + 1}")
                            for c in range(3)])
    return L, mesh, bu, bp, fixed


def _face_load(mesh, bu, L, traction_Pa: float):
    """Dead load: a uniform first Piola traction along x on the face x = L (N per dof)."""
    from skfem import FacetBasis, LinearForm

    fb = FacetBasis(mesh, bu.elem, facets=mesh.facets_satisfying(
        lambda x: np.isclose(x[0], L)), intorder=4)

    @LinearForm
    def load(v, w):
        return traction_Pa * v[0]

    return load.assemble(fb)


@pytest.mark.parametrize("stretch", [1.5, 0.7])
def test_uniaxial_dead_load_gives_the_exact_homogeneous_stretch(stretch):
    """A dead traction P = μ (λ − λ⁻²) on an incompressible cube (rollers on three faces)
    stretches it homogeneously by λ, the sides by λ^(−1/2), with p = μ (1 − 1/λ) (Ogden
    1984, §4.3): the FE represents the linear field exactly, so it is exact to the solver's
    tolerance — in tension and in compression."""
    from pipeline.mechanics.hyperelastic import NeoHookeanSolver

    L, mesh, bu, bp, fixed = _cube()
    solver = NeoHookeanSolver(bu, bp, MU, 0.5, fixed)
    f = _face_load(mesh, bu, L, MU * (stretch - stretch**-2))
    x, rep = solver.solve(f, steps=2)
    u, p = x[:bu.N], x[bu.N:]
    X = bu.doflocs
    ux = u[bu.nodal_dofs[0]]
    uy = u[bu.nodal_dofs[1]]
    xn, yn = X[0, bu.nodal_dofs[0]], X[1, bu.nodal_dofs[1]]
    np.testing.assert_allclose(ux, (stretch - 1) * xn, atol=1e-9 * L)
    np.testing.assert_allclose(uy, (stretch**-0.5 - 1) * yn, atol=1e-9 * L)
    np.testing.assert_allclose(p, MU * (1 - 1 / stretch), rtol=1e-6)
    assert rep.residual <= 1e-9 and rep.min_J == pytest.approx(1.0, abs=1e-9)


def test_a_compressible_cube_keeps_its_lateral_stress_free():
    """At ν = 0.3 the same dead load gives a homogeneous state with the lateral stress zero
    and J ≠ 1: P₂₂ = μ (a − 1/a) + p J / a = 0 with p = λ (J − 1) — solved here as a scalar
    problem for the stretches (λ₁, a) and compared."""
    from scipy.optimize import fsolve

    from pipeline.mechanics.hyperelastic import NeoHookeanSolver

    nu = 0.3
    lam = 2 * MU * nu / (1 - 2 * nu)
    T = 0.5 * MU
    L, mesh, bu, bp, fixed = _cube()
    x, _ = NeoHookeanSolver(bu, bp, MU, nu, fixed).solve(_face_load(mesh, bu, L, T))

    def eqs(v):
        l1, a = v
        J = l1 * a * a
        p = lam * (J - 1)
        return [MU * (l1 - 1 / l1) + p * J / l1 - T, MU * (a - 1 / a) + p * J / a]

    l1, a = fsolve(eqs, [1.2, 0.95])
    u = x[:bu.N]
    xn = bu.doflocs[0, bu.nodal_dofs[0]]
    yn = bu.doflocs[1, bu.nodal_dofs[1]]
    np.testing.assert_allclose(u[bu.nodal_dofs[0]], (l1 - 1) * xn, atol=1e-9 * L)
    np.testing.assert_allclose(u[bu.nodal_dofs[1]], (a - 1) * yn, atol=1e-9 * L)


def _facet_load(mesh, bu, where, traction):
    """Dead load: a uniform first Piola traction (3 components, Pa) on the facets ``where``."""
    from skfem import FacetBasis, LinearForm

    fb = FacetBasis(mesh, bu.elem, facets=mesh.facets_satisfying(where), intorder=4)

    @LinearForm
    def load(v, w):
        return sum(t * v[c] for c, t in enumerate(traction) if t)

    return load.assemble(fb)


def test_simple_shear_needs_the_normal_stress_difference_mu_gamma_squared():
    """Homogeneous simple shear u = (γ z, 0, 0) of an incompressible neo-Hookean cube, base
    bonded, in the state with σ_xx = 0: σ = μ B − μ(1 + γ²) I, so σ_xz = μγ and
    σ_yy = σ_zz = −μγ² (the normal stress difference σ_xx − σ_zz = μγ² of Rivlin 1948; Ogden
    1984, §5.1).  It is held by its dead first Piola tractions P N, P = σ F⁻ᵀ: (μγ, 0, −μγ²)
    on the top, ±(−μγ², 0, μγ(1 + γ²)) on x = L, 0 and ±(0, −μγ², 0) on y = L, 0.  The FE
    reproduces the field exactly, with p = −μγ²; a small-strain stress law would need
    P_zx = μγ and cannot.  The Cauchy stress is computed here from the FE gradient with the
    test's own formula σ = μ (F Fᵀ − I) + p I.  γ = 0.5, reached along the homogeneous states
    γ/4, γ/2, … (each solve starts from the last); from γ ≈ 0.8 the coarse cube's path under
    these compressive dead loads runs into a collapsing state (J → 0.58) first."""
    gamma = 0.5
    from skfem import Basis, ElementTetP1, ElementTetP2, ElementVector, MeshTet

    from pipeline.mechanics.hyperelastic import NeoHookeanSolver

    L = 1e-3
    t = np.linspace(0, L, 3)
    mesh = MeshTet.init_tensor(t, t, t)
    bu = Basis(mesh, ElementVector(ElementTetP2()), intorder=4)
    bp = Basis(mesh, ElementTetP1(), intorder=4)
    fixed = bu.get_dofs(lambda x: np.isclose(x[2], 0.0)).all()
    def loads(g: float):
        s, n = MU * g, MU * g**2
        f = _facet_load(mesh, bu, lambda x: np.isclose(x[2], L), (s, 0, -n))
        for face, sign in ((L, 1.0), (0.0, -1.0)):
            f = f + _facet_load(mesh, bu, lambda x, c=face: np.isclose(x[0], c),
                                (-sign * n, 0, sign * s * (1 + g**2)))
            f = f + _facet_load(mesh, bu, lambda x, c=face: np.isclose(x[1], c),
                                (0, -sign * n, 0))
        return f

    # along the family of homogeneous states: a load λ f(γ) is not one of them, and on the
    # way its compressive dead loads can find a collapsing state of the coarse mesh
    solver = NeoHookeanSolver(bu, bp, MU, 0.5, fixed)
    x = None
    for g in np.linspace(0.0, gamma, 5)[1:]:
        x, _ = solver.solve(loads(g), steps=1, x0=x)
    s, n = MU * gamma, MU * gamma**2
    u, p = x[:bu.N], x[bu.N:]
    zn = bu.doflocs[2, bu.nodal_dofs[0]]
    np.testing.assert_allclose(u[bu.nodal_dofs[0]], gamma * zn, atol=1e-8 * L)
    np.testing.assert_allclose(u[bu.nodal_dofs[1]], 0.0, atol=1e-8 * L)
    np.testing.assert_allclose(u[bu.nodal_dofs[2]], 0.0, atol=1e-8 * L)
    np.testing.assert_allclose(p, -n, rtol=1e-6)
    F = bu.interpolate(u).grad + np.eye(3)[:, :, None, None]
    B = np.einsum("ik...,jk...->ij...", F, F)
    eye = np.eye(3)[:, :, None, None]
    sigma = MU * (B - eye) + eye * np.asarray(bp.interpolate(p))
    np.testing.assert_allclose(sigma[0, 2], s, rtol=1e-6)
    np.testing.assert_allclose(sigma[0, 0] - sigma[2, 2], n, rtol=1e-6)
    np.testing.assert_allclose(sigma[1, 1] - sigma[2, 2], 0.0, atol=1e-6 * MU)
    np.testing.assert_allclose(sigma[0, 0], 0.0, atol=1e-6 * MU)


def test_a_step_that_cannot_converge_is_an_error_naming_how_far_the_load_got():
    """With the Newton budget cut to one iteration a large load cannot converge from rest:
    the load steps halve down to the smallest allowed and the error says which fraction of
    the load was reached (never a silently unconverged answer)."""
    from pipeline.mechanics.hyperelastic import ConvergenceError, NeoHookeanSolver

    L, mesh, bu, bp, fixed = _cube()
    solver = NeoHookeanSolver(bu, bp, MU, 0.5, fixed)
    f = _face_load(mesh, bu, L, -5.0 * MU)  # compression to λ ≈ 0.2
    with pytest.raises(ConvergenceError, match="did not converge beyond") as e:
        solver.solve(f, steps=1, max_iterations=1, min_step=0.25)
    assert 0.0 <= e.value.reached < 1.0


def test_the_tangent_is_the_residual_s_derivative():
    """At a strained, pressurised state (random u of 5 % strain, p ~ μ) the assembled tangent
    times a direction equals the central difference of the residual along it (to 1e-6): the
    Newton steps are exact, whatever the state."""
    from pipeline.mechanics.hyperelastic import NeoHookeanSolver

    L, mesh, bu, bp, fixed = _cube(2)
    for nu in (0.5, 0.4):
        solver = NeoHookeanSolver(bu, bp, MU, nu, fixed)
        rng = np.random.default_rng(1)
        x = np.concatenate([0.05 * L * rng.standard_normal(bu.N),
                            MU * rng.standard_normal(bp.N)])
        d = np.concatenate([L * rng.standard_normal(bu.N), MU * rng.standard_normal(bp.N)])
        r0, K, _ = solver._assemble(x)
        h = 1e-6
        rp, _, _ = solver._assemble(x + h * d, tangent=False)
        rm, _, _ = solver._assemble(x - h * d, tangent=False)
        fd = (rp - rm) / (2 * h)
        np.testing.assert_allclose(K @ d, fd, rtol=0, atol=1e-6 * np.abs(fd).max())


A = 1e-3  # contact radius of the scaled-down block problems


def test_the_large_strain_block_tends_to_the_linear_block_at_small_loads():
    """A shear of 10⁻⁴ μ on the contact: the neo-Hookean block's surface displacement is the
    linear (Taylor–Hood) block's within the two meshes' difference (measured 1.2 % on 0.5 mm
    elements, 0.5 % on 0.25 mm: the tetrahedra split the hexahedra differently), the surface
    stretch 1 to 10⁻⁴, and linear theory's symmetries under x → −x hold to that level."""
    from pipeline.mechanics.hyperelastic import LargeStrainBlock
    from pipeline.mechanics.layer import Block, LayerModel, disc

    blk = Block(8e-3, 8e-3, 2e-3, 2.4e6, 0.5)
    t = 1e-4 * MU
    x = np.array([0.0, 0.5e-3, 1.0e-3, 1.5e-3])
    big = LargeStrainBlock(blk, 0.5e-3, 1.5e-3, 2.0)
    r = big.solve(np.concatenate([x, -x]), 0 * np.concatenate([x, x]) + 0.3e-3,
                  shear_x=disc(t, A), steps=1)
    lin = LayerModel(blk, 0.5e-3, 1.5e-3, 2.0).solve(x, 0 * x + 0.3e-3, shear_x=disc(t, A))
    ux = r.u_m[0, :4]
    np.testing.assert_allclose(ux, lin.u_m[0], rtol=0, atol=0.025 * ux[0])
    np.testing.assert_allclose(r.u_m[0, 4:], ux, rtol=0, atol=0.025 * ux[0])  # u_x even in x
    np.testing.assert_allclose(r.u_m[2, 4:], -r.u_m[2, :4], atol=0.025 * ux[0])  # u_z odd
    np.testing.assert_allclose(r.stretch, 1.0, atol=1e-4)
    # the mirror y → −y: u_x and u_z even, u_y odd (the half model's other half)
    m = big.solve(np.array([1e-3, 1e-3]), np.array([0.4e-3, -0.4e-3]), shear_x=disc(t, A),
                  steps=1).u_m
    assert abs(m[1, 0]) > 1e-3 * abs(m[0, 0])
    np.testing.assert_allclose(m[:, 1] * [1, -1, 1], m[:, 0], rtol=1e-9)


def test_the_response_s_even_part_is_second_order_in_the_load():
    """Reversing the shear does not reverse the response at finite strain: the even part
    u(t) + u(−t) is the second-order term, so doubling the load multiplies it by 4 (within
    10 %: higher orders), while the odd part stays linear (×2); at 0.1 μ the even part is a
    few 10⁻³ of the odd one, the order of the strain."""
    from pipeline.mechanics.hyperelastic import LargeStrainBlock
    from pipeline.mechanics.layer import Block, disc

    blk = Block(8e-3, 8e-3, 2e-3, 2.4e6, 0.5)
    m = LargeStrainBlock(blk, 0.7e-3, 1.4e-3, 2.0)  # coarse: the scaling holds on any mesh
    x = np.array([-1.0e-3, 0.0, 1.0e-3])
    y = np.full(3, 0.3e-3)
    u = {s: m.solve(x, y, shear_x=disc(s * MU, A), steps=1).u_m for s in (0.05, -0.05, 0.1,
                                                                           -0.1)}
    even1, even2 = u[0.05] + u[-0.05], u[0.1] + u[-0.1]
    odd1, odd2 = u[0.05] - u[-0.05], u[0.1] - u[-0.1]
    k = np.argmax(np.abs(even1))
    assert even2.ravel()[k] / even1.ravel()[k] == pytest.approx(4.0, rel=0.1)
    np.testing.assert_allclose(odd2[0], 2 * odd1[0], rtol=0.01)
    ratio = np.abs(even2).max() / np.abs(odd2[0]).max()
    assert 1e-4 < ratio < 0.1


def test_the_solve_s_shortcuts_leave_its_answer_unchanged(monkeypatch):
    """The large-strain correction's economies — Newton from the linear solution (or, warm,
    from the last state moved by the linear response to the change of load), the multigrid
    preconditioner of the first tangent kept for the later ones, rebuilt when MINRES stalls —
    reach the equilibrium that load steps from rest with exact LU solves reach (to the
    Newton tolerance); a guess that inverts elements is abandoned for load steps from rest."""
    from pipeline.mechanics import hyperelastic
    from pipeline.mechanics.hyperelastic import LargeStrainBlock
    from pipeline.mechanics.layer import Block, disc

    blk = Block(8e-3, 8e-3, 2e-3, 2.4e6, 0.5)
    x = np.array([-1.0e-3, 0.0, 0.5e-3, 1.0e-3])
    y = np.full(4, 0.3e-3)

    def loads(s):
        return {"shear_x": disc(s * MU, A), "pressure": disc(0.3 * MU, A)}

    def reference(s):
        m = LargeStrainBlock(blk, 0.7e-3, 1.4e-3, 2.0, method="direct")
        f = m.load_vector(**loads(s))
        u, rep = m.solver.solve(f, steps=4)
        assert rep.steps >= 2 and not rep.guess_abandoned
        return m, u

    ref, u1 = reference(0.3)
    _, u2 = reference(0.33)
    scale = np.abs(u1).max()
    amg = LargeStrainBlock(blk, 0.7e-3, 1.4e-3, 2.0, method="amg")
    c1 = amg.correction(x, y, **loads(0.3))
    assert c1.report.steps == 1 and not c1.report.guess_abandoned  # the linear guess served
    np.testing.assert_allclose(amg._state[0], u1, rtol=0, atol=1e-7 * scale)
    c2 = amg.correction(x, y, **loads(0.33), warm=True)
    assert c2.report.steps == 1
    np.testing.assert_allclose(amg._state[0], u2, rtol=0, atol=1e-7 * scale)
    assert amg.solver.preconditioner_rebuilds == 0
    # a preconditioner that cannot keep up is rebuilt, and the answer does not move
    monkeypatch.setattr(hyperelastic, "REUSED_MAXITER", 1)
    stale = LargeStrainBlock(blk, 0.7e-3, 1.4e-3, 2.0, method="amg")
    stale.correction(x, y, **loads(0.3))
    assert stale.solver.preconditioner_rebuilds > 0
    np.testing.assert_allclose(stale._state[0], u1, rtol=0, atol=1e-7 * scale)
    # a guess that fails drops the kept preconditioner: the steps from rest build their own
    # (every build is a rebuild after a stalled MINRES or the fresh one after a reset: a
    # reset that kept the old one would leave a build short)
    from pipeline.mechanics import solvers

    builds, real = [], solvers.saddle_preconditioner
    monkeypatch.setattr(solvers, "saddle_preconditioner",
                        lambda *a, **k: builds.append(1) or real(*a, **k))
    before, kept = amg.solver.preconditioner_resets, amg.solver._preconditioner
    rebuilt = amg.solver.preconditioner_rebuilds
    fold = np.zeros_like(u1)
    fold[:amg.basis_u.N] = np.random.default_rng(1).normal(0, 0.5e-3, amg.basis_u.N)
    u, rep = amg.solver.solve(amg.load_vector(**loads(0.3)), steps=4, x0=fold)
    assert rep.guess_abandoned and amg.solver.preconditioner_resets == before + 1
    assert kept is not None and amg.solver._preconditioner is not kept
    assert len(builds) == amg.solver.preconditioner_rebuilds - rebuilt + 1
    np.testing.assert_allclose(u, u1, rtol=0, atol=1e-7 * scale)
    # a guess that folds the block (J < 0): from rest instead
    bad = np.zeros_like(u1)
    bad[:ref.basis_u.N] = np.random.default_rng(0).normal(0, 0.5e-3, ref.basis_u.N)
    u, rep = ref.solver.solve(ref.load_vector(**loads(0.3)), steps=4, x0=bad)
    assert rep.guess_abandoned and rep.steps >= 2
    np.testing.assert_allclose(u, u1, rtol=0, atol=1e-7 * scale)


def test_a_mesh_over_the_memory_budget_is_refused_before_it_is_built():
    import time

    from pipeline.errors import InputError
    from pipeline.mechanics.hyperelastic import BYTES_PER_TET, LargeStrainBlock, memory_estimate
    from pipeline.mechanics.layer import Block, LayerModel

    b = Block(8e-3, 6e-3, 3e-3, 2.4e6, 0.5)
    m = LargeStrainBlock(b, 1.0e-3, 1.5e-3)
    # the size counted from the axes is the built mesh's own
    assert memory_estimate(b, 1.0e-3, 1.5e-3).bytes == BYTES_PER_TET * m.mesh.t.shape[1]
    assert m.size.dofs == m.basis_u.N + m.basis_p.N
    # refined about the contact's edge: the estimate counts the refined mesh
    r = LargeStrainBlock(b, 1.0e-3, 2.0e-3, edge_radius_m=1.4e-3, edge_halvings=2)
    est = memory_estimate(b, 1.0e-3, 2.0e-3, edge_radius_m=1.4e-3, edge_halvings=2).bytes
    assert est == BYTES_PER_TET * r.mesh.t.shape[1] > 2 * memory_estimate(b, 1e-3, 2e-3).bytes
    assert r.size.dofs == r.basis_u.N + r.basis_p.N
    # a cell in µm where mm was meant: refused at once, naming the cell and the estimate
    t0 = time.perf_counter()
    with pytest.raises(InputError, match=r"fine_cell_m = 1e-06 m over .* block \(\d+ "
                                         r"tetrahedra, \d+ unknowns\) needs ~\S+ [TGP]?B"):
        LargeStrainBlock(b, 1e-6, 1.5e-3)
    with pytest.raises(InputError, match="over the memory budget of 1 MB"):
        LayerModel(b, 1e-3, 1.5e-3, max_memory="1MB")
    assert time.perf_counter() - t0 < 5


def test_the_edge_refinement_halves_the_cells_about_the_contact_s_edge():
    """Each halving halves the longest edges within a band about the circle r = a on the top
    (bisection by longest edge, to a size, not a count): the mesh still fills the half block
    (its volume), the cells at the edge shrink by 2 per halving, the closure's reach stays
    within a cell of the band, and the cells beyond are left alone."""
    from skfem import MeshTet

    from pipeline.mechanics.hyperelastic import refine_at_edge
    from pipeline.mechanics.layer import Block, block_axes

    blk = Block(8e-3, 8e-3, 2.1e-3, 2.4e6, 0.5)  # three cubic cells deep
    x, y, z = block_axes(blk, 0.7e-3, 2.8e-3, 2.0)
    base = MeshTet.init_tensor(np.concatenate([-x[:0:-1], x]), y, z)

    def volume(m):
        p = m.p[:, m.t]
        return np.abs(np.linalg.det(np.transpose(p[:, 1:] - p[:, :1], (2, 1, 0)))).sum() / 6

    def longest_edges(m, lo, hi):
        c = m.p[:, m.t].mean(axis=1)
        r = np.hypot(c[0], c[1])
        p = m.p[:, m.t[:, (r >= lo) & (r < hi) & (c[2] > z[-1] - 0.3e-3)]]
        return np.max([np.linalg.norm(p[:, i] - p[:, j], axis=0)
                       for i in range(4) for j in range(i + 1, 4)], axis=0)

    h0 = np.sqrt(3) * 0.7e-3  # the fine cell's diagonal
    assert longest_edges(base, 1.35e-3, 1.55e-3).max() == pytest.approx(h0)
    import logging

    level = logging.getLogger("skfem.mesh.mesh").level
    for n in (1, 2):
        m = refine_at_edge(base, z[-1], 1.45e-3, 0.7e-3, n)
        assert logging.getLogger("skfem.mesh.mesh").level == level  # skfem's log restored
        assert volume(m) == pytest.approx(8e-3 * 4e-3 * 2.1e-3, rel=1e-12)
        assert longest_edges(m, 1.35e-3, 1.55e-3).max() == pytest.approx(h0 / 2**n, rel=0.01)
        assert longest_edges(m, 0.0, 0.5e-3).min() > 0.4 * h0  # the closure's reach
        np.testing.assert_allclose(np.sort(longest_edges(m, 3.5e-3, 9e-3)),
                                   np.sort(longest_edges(base, 3.5e-3, 9e-3)))  # untouched


def test_the_finite_strain_correction_converges_as_the_edge_is_refined():
    """Δ = u_NL − u_lin of the seed's contact (uniform 0.4 MPa stepping to zero at r = a, the
    Hertz pressure; a = 1.455 mm on an 8 × 8 × 2 mm block, a/1.5 cells) on the mesh halved
    0, 1, 2 times about the edge: the change of Δ_x within a/2 of the edge shrinks by more
    than 2 per halving (measured 3.1 and 3.1, and 0.19 µm rms at the third halving, of a
    12 µm Δ), and Δ at the apex settles (7.52, 8.41, 8.38 µm: the first halving's closure
    reaches it on cells this coarse, the second moves it 0.3 %).  A mesh that does not
    refine fails it."""
    from pipeline.mechanics.hertz import hertz_sphere
    from pipeline.mechanics.hyperelastic import LargeStrainBlock
    from pipeline.mechanics.layer import Block

    blk = Block(8e-3, 8e-3, 2e-3, 2.4e6, 0.5)
    hz = hertz_sphere(1.4, 9.4e-3, 2.4e6, 0.5)
    a = hz.radius_m
    x, y = np.linspace(-2.2 * a, 2.2 * a, 45), np.linspace(-1.6 * a, 1.6 * a, 33)
    X, Y = np.meshgrid(x, y)
    edge = np.abs(np.hypot(X, Y) - a) < 0.5 * a
    dx = []
    for n in (0, 1, 2):
        m = LargeStrainBlock(blk, a / 1.5, 2 * a, 2.0, edge_radius_m=a, edge_halvings=n)
        d, _ = m.correction_on_grid(x, y, shear_x=lambda X, Y: np.where(
            np.hypot(X, Y) < a, -0.4e6, 0.0), pressure=lambda X, Y: hz.pressure(np.hypot(X, Y)))
        dx.append(d[0])
    change = [np.sqrt(np.mean((dx[k + 1] - dx[k])[edge] ** 2)) for k in (0, 1)]
    assert 0 < change[1] < 0.5 * change[0]
    assert change[1] < 0.1 * np.abs(dx[2]).max()
    apex = [d[16, 22] for d in dx]  # x = y = 0
    assert apex[2] == pytest.approx(apex[1], rel=0.01)
