"""Linear viscoelastic rubber: the generalized Maxwell (Prony) model and its complex modulus.

G(t) = G_∞ + Σ G_i e^{−t/τ_i}, so G*(ω) = G_∞ + Σ G_i iωτ_i / (1 + iωτ_i) (e^{iωt} convention:
G'' > 0 for ω > 0, and G*(−ω) = conj G*(ω)).  The contact modulus of a half-space is
E*(ω) = 2 G*(ω) / (1 − ν) (= 4 G* for incompressible rubber).

Sources of a model: the scene (``[material] equilibrium_shear_modulus_Pa``,
``shear_moduli_Pa``, ``relaxation_times_s``), a Prony CSV (``relaxation_time_s,
shear_modulus_Pa``, the equilibrium term on a row with ``inf``), or DMTA isotherms turned into a
master curve (:func:`master_curve`) and fitted (:func:`fit_prony`).  The default PDMS model of
docs/physics.md §5 is :func:`default_pdms` (also ``data_samples/pdms_default_prony.csv``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize

from pipeline.errors import InputError


@dataclass(frozen=True)
class Prony:
    """A generalized Maxwell model (shear moduli in Pa, times in s).

    Attributes
    ----------
    equilibrium_Pa
        G_∞ (≥ 0).
    moduli_Pa, times_s
        G_i (≥ 0) and τ_i (> 0), same length.
    poisson_ratio
        ν of the contact modulus E* = 2G*/(1 − ν); 0.5 for rubber.
    source
        Where the model came from (for the record).
    """

    equilibrium_Pa: float
    moduli_Pa: tuple[float, ...]
    times_s: tuple[float, ...]
    poisson_ratio: float = 0.5
    source: str = "scene"

    def __post_init__(self) -> None:
        g, t = np.asarray(self.moduli_Pa, float), np.asarray(self.times_s, float)
        if g.shape != t.shape:
            raise InputError(f"{self.source}: {g.size} shear moduli but {t.size} relaxation "
                             "times")
        if self.equilibrium_Pa < 0 or np.any(g < 0) or not np.all(np.isfinite(g)):
            raise InputError(f"{self.source}: shear moduli must be finite and >= 0")
        if np.any(t <= 0) or not np.all(np.isfinite(t)):
            raise InputError(f"{self.source}: relaxation times must be finite and > 0")
        if self.equilibrium_Pa + g.sum() <= 0:
            raise InputError(f"{self.source}: the model has no stiffness (all moduli zero)")

    def shear_modulus(self, omega: ArrayLike) -> NDArray[np.complex128]:
        """G*(ω), Pa, at angular frequencies ω (rad/s, any sign)."""
        w = np.asarray(omega, float)[..., None]
        t = np.asarray(self.times_s, float)
        iwt = 1j * w * t
        return self.equilibrium_Pa + np.sum(np.asarray(self.moduli_Pa) * iwt / (1 + iwt),
                                            axis=-1)

    def contact_modulus(self, omega: ArrayLike) -> NDArray[np.complex128]:
        """E*(ω) = 2 G*(ω) / (1 − ν), Pa."""
        return 2.0 * self.shear_modulus(omega) / (1.0 - self.poisson_ratio)

    @property
    def glassy_Pa(self) -> float:
        """G(0⁺) = G_∞ + Σ G_i, Pa."""
        return float(self.equilibrium_Pa + np.sum(self.moduli_Pa))

    @property
    def longest_time_s(self) -> float:
        """The slowest relaxation time carrying modulus, s (0 for an elastic model)."""
        t = [ti for ti, g in zip(self.times_s, self.moduli_Pa, strict=True) if g > 0]
        return max(t) if t else 0.0

    def to_dict(self) -> dict:
        return {"equilibrium_shear_modulus_Pa": self.equilibrium_Pa,
                "shear_moduli_Pa": list(self.moduli_Pa),
                "relaxation_times_s": list(self.times_s), "poisson_ratio": self.poisson_ratio,
                "source": self.source}

    def save_csv(self, path: str | Path) -> None:
        """Write the model as a Prony CSV (readable by :func:`read_prony_csv`)."""
        from pipeline.io import atomic_write

        with atomic_write(Path(path), "w") as f:
            f.write("relaxation_time_s,shear_modulus_Pa\n")
            f.write(f"inf,{self.equilibrium_Pa:.9g}\n")
            for t, g in zip(self.times_s, self.moduli_Pa, strict=True):
                f.write(f"{t:.9g},{g:.9g}\n")


def elastic(youngs_modulus_Pa: float, poisson_ratio: float = 0.5) -> Prony:
    """A purely elastic material as a (term-less) Prony model."""
    return Prony(youngs_modulus_Pa / (2 * (1 + poisson_ratio)), (), (), poisson_ratio,
                 source="elastic")


def default_pdms() -> Prony:
    """The plausible PDMS model of docs/physics.md §5 (an estimate, not a fit): G_∞ = 0.60 MPa, one
    term per decade τ = 10² … 10⁻⁸ s with G_i = 9.0e3 · 10^(0.22 k) Pa for τ = 10^−k s, and
    glassy terms 2e8 Pa (1e-11 s) and 5e8 Pa (1e-12 s)."""
    ks = np.arange(-2, 9)
    times = [10.0 ** (-k) for k in ks] + [1e-11, 1e-12]
    moduli = [9.0e3 * 10 ** (0.22 * k) for k in ks] + [2e8, 5e8]
    return Prony(0.60e6, tuple(moduli), tuple(times), 0.5,
                 source="default PDMS (docs/physics.md §5)")


def read_prony_csv(path: str | Path, poisson_ratio: float = 0.5) -> Prony:
    """Read ``relaxation_time_s,shear_modulus_Pa`` rows; ``inf`` marks G_∞."""
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: Prony file not found")
    try:
        df = pd.read_csv(path)
    except Exception as exc:  # noqa: BLE001 - any parse failure is the user's file
        raise InputError(f"{path}: not a readable CSV ({exc})") from None
    for col in ("relaxation_time_s", "shear_modulus_Pa"):
        if col not in df.columns:
            raise InputError(f"{path}: missing column {col!r} (columns: {list(df.columns)})")
    t = pd.to_numeric(df["relaxation_time_s"], errors="coerce").to_numpy(float)
    g = pd.to_numeric(df["shear_modulus_Pa"], errors="coerce").to_numpy(float)
    bad = np.flatnonzero(np.isnan(t) | np.isnan(g))
    if bad.size:
        raise InputError(f"{path}: row {bad[0] + 2}: non-numeric value")
    inf = np.isinf(t)
    if inf.sum() > 1:
        raise InputError(f"{path}: more than one equilibrium (inf) row")
    if inf.sum() == 0 or g[inf].sum() <= 0:
        # without G∞ the model is a liquid: no static stiffness, a singular elastic solve
        raise InputError(f"{path}: no equilibrium row with a positive modulus (a row "
                         "'inf,G_inf' with relaxation_time_s = inf): a rubber is a solid, "
                         "its relaxed shear modulus G∞ > 0")
    return Prony(float(g[inf].sum()), tuple(g[~inf]), tuple(t[~inf]), poisson_ratio,
                 source=str(path))


# --- master curve from DMTA isotherms ---------------------------------------------------------


@dataclass(frozen=True)
class MasterCurve:
    """Isotherms shifted onto a reference temperature.

    Attributes
    ----------
    reference_C
        T_ref, °C.
    temperatures_C, log_shift
        Each isotherm's temperature and log10 a_T (frequencies are multiplied by a_T).
    wlf_C1, wlf_C2
        WLF fit log a_T = −C1 (T − T_ref)/(C2 + T − T_ref) (C2 in K).
    wlf_rms
        RMS of the WLF fit in decades.
    frequency_Hz, storage_Pa, loss_Pa
        The shifted data, sorted by reduced frequency.
    """

    reference_C: float
    temperatures_C: NDArray
    log_shift: NDArray
    wlf_C1: float
    wlf_C2: float
    wlf_rms: float
    frequency_Hz: NDArray
    storage_Pa: NDArray
    loss_Pa: NDArray


SUPERPOSITION_TOLERANCE_DEC = 0.1  # RMS mismatch of log G', log G'' after the best shift


def _pair_shift(f_ref, g_ref, f, g) -> tuple[float, float] | None:
    """log10 shift s that puts isotherm (f, g) onto (f_ref, g_ref), and the RMS mismatch of
    log G', log G'' (decades) over the overlap at that shift."""
    lf_ref, lf = np.log10(f_ref), np.log10(f)

    def cost(s):
        lo, hi = max(lf_ref.min(), lf.min() + s), min(lf_ref.max(), lf.max() + s)
        if hi - lo <= 0:
            return np.inf
        grid = np.linspace(lo, hi, 25)
        out = 0.0
        for a, b in zip(g_ref, g, strict=True):
            ia = np.interp(grid, lf_ref, np.log10(a))
            ib = np.interp(grid, lf + s, np.log10(b))
            out += np.mean((ia - ib) ** 2)
        return out

    span = (lf_ref.max() - lf_ref.min()) + (lf.max() - lf.min())
    trial = np.linspace(-span, span, 161)
    costs = np.array([cost(s) for s in trial])
    if not np.isfinite(costs).any():
        return None
    i = int(np.argmin(costs))
    lo, hi = trial[max(i - 1, 0)], trial[min(i + 1, trial.size - 1)]
    res = optimize.minimize_scalar(cost, bounds=(lo, hi), method="bounded")
    return float(res.x), float(np.sqrt(res.fun / 2))


def master_curve(path: str | Path, reference_C: float) -> MasterCurve:
    """Build a master curve from a DMTA CSV (``temperature_C, frequency_Hz, storage_Pa,
    loss_Pa``): each isotherm is shifted horizontally onto its warmer neighbour where their
    log G' and log G'' overlap, the shifts are chained to ``reference_C``, and WLF is fitted to
    them.

    Raises
    ------
    InputError
        Missing columns, non-positive moduli or frequencies, fewer than two isotherms,
        isotherms that do not overlap after any shift.
    """
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: DMTA file not found")
    df = pd.read_csv(path)
    cols = ("temperature_C", "frequency_Hz", "storage_Pa", "loss_Pa")
    for c in cols:
        if c not in df.columns:
            raise InputError(f"{path}: missing column {c!r} (columns: {list(df.columns)})")
    for c in cols[1:]:
        v = pd.to_numeric(df[c], errors="coerce").to_numpy(float)
        bad = np.flatnonzero(~(v > 0))
        if bad.size:
            raise InputError(f"{path}: row {bad[0] + 2}: {c} must be > 0, got "
                             f"{df[c].iloc[bad[0]]!r}")
    temps = np.sort(df["temperature_C"].unique())[::-1]  # warm to cold
    if temps.size < 2:
        raise InputError(f"{path}: a master curve needs at least two isotherms, got "
                         f"{temps.size}")
    curves = []
    for T in temps:
        d = df[df["temperature_C"] == T].sort_values("frequency_Hz")
        curves.append((d["frequency_Hz"].to_numpy(float),
                       (d["storage_Pa"].to_numpy(float), d["loss_Pa"].to_numpy(float))))
    shifts = [0.0]
    for k in range(1, temps.size):
        found = _pair_shift(curves[k - 1][0], curves[k - 1][1], curves[k][0], curves[k][1])
        if found is None or found[1] > SUPERPOSITION_TOLERANCE_DEC:
            how = "" if found is None else f" (best mismatch {found[1]:.2f} decades)"
            raise InputError(f"{path}: the isotherms at {temps[k - 1]:g} °C and {temps[k]:g} °C "
                             f"do not overlap for any shift{how}: time–temperature "
                             "superposition cannot join them")
        shifts.append(shifts[-1] + found[0])
    shifts = np.array(shifts)
    shifts -= np.interp(reference_C, temps[::-1], shifts[::-1])  # a_T(T_ref) = 1

    def wlf(T, c1, c2):
        return -c1 * (T - reference_C) / (c2 + T - reference_C)

    import warnings

    try:
        with warnings.catch_warnings():  # two isotherms fit WLF exactly: no covariance
            warnings.simplefilter("ignore", optimize.OptimizeWarning)
            (c1, c2), _ = optimize.curve_fit(wlf, temps, shifts, p0=(8.0, 150.0),
                                             maxfev=20000)
        rms = float(np.sqrt(np.mean((wlf(temps, c1, c2) - shifts) ** 2)))
    except RuntimeError:
        c1, c2, rms = math.nan, math.nan, math.nan
    f = np.concatenate([c[0] * 10 ** s for c, s in zip(curves, shifts, strict=True)])
    g1 = np.concatenate([c[1][0] for c in curves])
    g2 = np.concatenate([c[1][1] for c in curves])
    o = np.argsort(f)
    return MasterCurve(reference_C, temps, shifts, float(c1), float(c2), rms, f[o], g1[o], g2[o])


def fit_prony(frequency_Hz: ArrayLike, storage_Pa: ArrayLike, loss_Pa: ArrayLike,
              per_decade: float = 1.0, poisson_ratio: float = 0.5,
              source: str = "fit") -> tuple[Prony, float]:
    """Non-negative least-squares Prony fit of G', G'' (relative residuals), with τ on a
    log-spaced grid covering the data (``per_decade`` terms a decade, one decade beyond each
    end).  Returns the model and the RMS relative misfit."""
    f = np.asarray(frequency_Hz, float)
    g1, g2 = np.asarray(storage_Pa, float), np.asarray(loss_Pa, float)
    w = 2 * np.pi * f
    lo, hi = np.floor(np.log10(1 / w.max())) - 1, np.ceil(np.log10(1 / w.min())) + 1
    taus = 10 ** np.arange(lo, hi + 1e-9, 1.0 / per_decade)
    wt = w[:, None] * taus[None, :]
    A1 = np.hstack([np.ones((w.size, 1)), wt**2 / (1 + wt**2)]) / g1[:, None]
    A2 = np.hstack([np.zeros((w.size, 1)), wt / (1 + wt**2)]) / g2[:, None]
    A = np.vstack([A1, A2])
    b = np.concatenate([np.ones(w.size), np.ones(w.size)])
    x, rnorm = optimize.nnls(A, b, maxiter=50 * A.shape[1])
    model = Prony(float(x[0]), tuple(x[1:]), tuple(taus), poisson_ratio, source)
    return model, float(rnorm / np.sqrt(b.size))


def plot_prony(model: Prony, path: str | Path, data: MasterCurve | None = None) -> None:
    """G'(f), G''(f) and tan δ of a model (and the master-curve data), to PNG or SVG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = np.logspace(-3, 12, 400)
    G = model.shear_modulus(2 * np.pi * f)
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.6), constrained_layout=True)
    ax[0].loglog(f, G.real, label="G′ model")
    ax[0].loglog(f, G.imag, label="G″ model")
    if data is not None:
        ax[0].loglog(data.frequency_Hz, data.storage_Pa, ".", ms=3, label="G′ data")
        ax[0].loglog(data.frequency_Hz, data.loss_Pa, ".", ms=3, label="G″ data")
    ax[0].set_xlabel("frequency (Hz)")
    ax[0].set_ylabel("modulus (Pa)")
    ax[0].legend(fontsize=8)
    ax[1].semilogx(f, G.imag / G.real)
    ax[1].set_xlabel("frequency (Hz)")
    ax[1].set_ylabel("tan δ")
    fig.suptitle(model.source, fontsize=9)
    fig.savefig(path)
    plt.close(fig)


__all__ = ["MasterCurve", "Prony", "default_pdms", "elastic", "fit_prony", "master_curve",
           "plot_prony", "read_prony_csv"]
