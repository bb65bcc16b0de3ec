"""Regularised, aperiodic inversion of a lateral displacement field into shear and pressure.

Model: u = K t + c on the cells of the displacement grid that hold data, where t are the
tractions (t_x, t_y) on the *support* (the contact region and a margin) of a traction grid whose
cells are ``factor`` × ``factor`` displacement cells, K is the exact cell-integrated
Boussinesq–Cerruti operator (plus the bonded-layer correction for a finite block) applied by
zero-padded FFT convolution — nothing is periodic, so the net force is not lost —, and c is a
free rigid offset per component (the field's absolute zero is unknown).  Minimised:

    χ²(t, c) + λ Σ |t|²,    χ² = Σ_cells ((K t + c − u) / σ)²  [+ the force rows]

The offsets are eliminated exactly (a weighted projection), the measured friction force, when
given, enters as two more observations with their own uncertainty.  The solve is a hybrid
Golub–Kahan (LSQR-type) bidiagonalisation with full reorthogonalisation: one Krylov basis
serves every λ, so the regularisation is chosen on the small projected problem — discrepancy
principle χ² = number of data; where σ cannot be right, the discrepancy with σ scaled to the
field's own noise (:mod:`.noise`), else maximum likelihood, each said in a warning — at no extra
operator cost, and the iteration stops when the chosen solution no longer changes.  The same
basis gives the posterior covariance (KᵀWK + λI)⁻¹: exact on the Krylov subspace, the prior's
1/λ outside it (conservative), so standard-deviation maps cost one small matrix product.

A ``draft`` path (:func:`fourier_shear`) bins and fills the field and divides by the Fourier
Green's tensor (periodic, Tikhonov by the same λ rule): a quick look, with the known loss of
net force of periodic inversions corrected by the force log when one is given.

The package, one module per concept:

- :mod:`.operators` — the surface kernel, the traction grid and support, the shear operator;
- :mod:`.priors` — what the tractions look like before the data (the prior S of x = S z);
- :mod:`.krylov` — the Krylov–Tikhonov solve, the one λ rule, the posterior;
- :mod:`.shear` — the shear solve on a field (offsets, force rows, the prior);
- :mod:`.fourier` — the ``draft`` path;
- :mod:`.pressure` — the pressure from the lens and the normal–tangential coupling;
- :mod:`.locate` — the contact's apex and radius from the shear map's edge;
- :mod:`.maps` — pressure then shear into a :class:`StressMap` and its files;
- :mod:`.stage` — the ``invert`` stage: the measured load, the checks, the run adapter.
"""

from pipeline.inversion.fourier import FourierShear, bin_field, fourier_shear
from pipeline.inversion.krylov import KrylovTikhonov, choose_lambda, krylov_tikhonov
from pipeline.inversion.locate import ContactLocation, locate_contact
from pipeline.inversion.maps import StressMap, invert_displacement
from pipeline.inversion.operators import (
    ShearOperator,
    contact_support,
    surface_kernel,
    traction_grid,
)
from pipeline.inversion.pressure import PressureSolution, pressure_from_lens
from pipeline.inversion.priors import PRIORS, IdentityPrior, SmoothPrior, make_prior
from pipeline.inversion.shear import ShearInversion, invert_shear
from pipeline.inversion.stage import InvertSummary, MeasuredLoad, invert_scene, measured_load

__all__ = ["PRIORS", "ContactLocation", "FourierShear", "IdentityPrior", "InvertSummary",
           "KrylovTikhonov", "MeasuredLoad", "PressureSolution", "ShearInversion", "ShearOperator",
           "SmoothPrior", "StressMap", "bin_field", "choose_lambda", "contact_support",
           "fourier_shear", "invert_displacement", "invert_scene", "invert_shear",
           "krylov_tikhonov", "locate_contact", "make_prior", "measured_load", "pressure_from_lens",
           "surface_kernel", "traction_grid"]
